"""Every parameter of mikes, with its default, unit and meaning: the one place of defaults.

One frozen dataclass per module (beluga's habit: one parameter struct per model). Field names
carry their unit (``_mm``, ``_deg``, ``_s``). Each field is declared with :func:`param`, whose
``doc`` and ``unit`` become the comment in config/mikes.yaml (``mikes config defaults``
regenerates it) and whose ``min``/``max`` are checked when a config is loaded.

Conventions (robot.md): positions in mm in the map frame, which is the map file's world frame
(an SVG's lower-left corner at 0, 0; a ROS map's REP 105 ``map`` frame), y up; headings in
degrees clockwise from map up; lidar angles in degrees clockwise from the robot's front.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from mikes.webtoken import DEFAULT_TOKEN, serving_problem


def param(
    default: Any,
    doc: str,
    unit: str | None = None,
    *,
    min: float | None = None,  # noqa: A002 - reads naturally at the call sites
    max: float | None = None,  # noqa: A002
    nonempty: bool = False,
    secret: bool = False,
) -> Any:
    """A config field: its default, a one-line meaning, its unit and its allowed range.

    A ``secret`` value is never shown in an error message."""
    meta = {"doc": doc, "unit": unit, "min": min, "max": max, "nonempty": nonempty,
            "secret": secret}
    if isinstance(default, list | dict):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


def section(cls: type, doc: str) -> Any:
    """A nested section of the config, built from its class's defaults."""
    return field(default_factory=cls, metadata={"doc": doc})


# --------------------------------------------------------------------------------------------
# The robot's body


@dataclass(frozen=True)
class RobotParams:
    """Geometry of Mikeš (robot.md, base-protocol.md)."""

    wheel_base_mm: float = param(
        325.0, "distance between the wheel centres", "mm", min=50, max=2000
    )
    wheel_perimeter_mm: float = param(
        493.0, "wheel perimeter used for odometry (the old code's integer of 157·π)", "mm",
        min=10, max=5000,
    )
    ticks_per_revolution: int = param(144, "encoder ticks per wheel revolution", min=1, max=100000)
    radius_mm: float = param(
        250.0, "radius of a circle that holds the robot's body (walls are grown by it)", "mm",
        min=50, max=2000,
    )
    lidar_offset_mm: float = param(
        70.0, "how far the lidar sits ahead of the axle centre", "mm", min=-1000, max=1000
    )
    lidar_rear_sector_deg: list[float] = param(
        [120.0, 240.0],
        "lidar angles [from, to] hidden by the robot's own frame; those beams are ignored",
        "deg clockwise from front",
    )


# --------------------------------------------------------------------------------------------
# The building map


@dataclass(frozen=True)
class MapParams:
    """How the map file becomes a corridor, a planner grid and a distance field."""

    path: str = param("maps/pavilion_i.svg", "map file: the lab's SVG or a ROS map_server YAML",
                      nonempty=True)
    grid_cell_mm: float = param(250.0, "planner grid cell side", "mm", min=10, max=2000)
    inflation_cells: int = param(
        1, "cells next to a blocked cell that are blocked too (walls grown by the robot)",
        min=0, max=20,
    )
    distance_field_cell_mm: float = param(
        50.0, "resolution of the distance-to-nearest-wall field used by the localizer", "mm",
        min=5, max=1000,
    )
    distance_field_max_mm: float = param(
        2000.0, "distances in the field are capped at this value", "mm", min=100, max=100000
    )
    glass_doors: list[str] = param(
        [], "door names whose doorway is glass: lidar beams pass through it"
    )
    snap_tolerance_mm: float = param(
        10.0, "wall endpoints closer than this are the same corner when polygons are assembled",
        "mm", min=0, max=1000,
    )
    door_goal_margin_mm: float = param(
        50.0, "a door's goal point is clear of every wall by the robot's radius plus this", "mm",
        min=0, max=5000,
    )


# --------------------------------------------------------------------------------------------
# Serial links


@dataclass(frozen=True)
class BaseLinkParams:
    """The Arduino base board's serial link (base-protocol.md)."""

    device: str = param("/dev/base", "serial device of the base board", nonempty=True)
    baud: int = param(115200, "baud rate, 8N1", min=1200, max=4000000)
    firmware: Literal["current", "2017", "2016"] = param(
        "current", "status-line variant: current (timestamp first), 2017 (no timestamp), "
        "2016 (no timestamp, trailing debug field)"
    )
    stale_after_ms: float = param(
        200.0, "the link is stale after this long without a status line", "ms", min=10, max=10000
    )
    reconnect_min_s: float = param(0.1, "first reconnect delay after a failure", "s", min=0.01,
                                   max=60)
    reconnect_max_s: float = param(2.0, "longest reconnect delay (doubles up to it)", "s",
                                   min=0.01, max=600)
    max_ticks_per_s: float = param(
        600.0, "fastest plausible wheel (ticks/s); a larger counter change is a discontinuity "
        "the link hides with an offset", "ticks/s", min=10, max=100000,
    )
    reopen_after_silence_s: float = param(
        2.0, "no byte for this long while status lines are on: close and reopen the port "
        "(0 = never)", "s", min=0, max=600,
    )
    write_timeout_ms: float = param(
        50.0, "longest one command write may block (a stuck port: the command is dropped, a "
        "failed @S is tried again); the stop path's budget counts on it", "ms", min=5, max=500,
    )


@dataclass(frozen=True)
class LidarLinkParams:
    """The RPLidar A2's serial link (rplidar-protocol.md)."""

    device: str = param("/dev/lidar", "serial device of the lidar", nonempty=True)
    bauds: list[int] = param(
        [115200, 256000], "baud rates probed with GET_INFO, in order (A2M8 115200, A2M12 256000)"
    )
    motor_pwm: int = param(660, "motor PWM while scanning (660 ≈ 10 Hz)", min=0, max=1023)
    spinup_s: float = param(1.5, "wait after starting the motor before scanning", "s", min=0,
                            max=10)
    scan_mode: Literal["express", "standard"] = param(
        "express", "preferred scan mode; standard is used when express is not supported"
    )
    stale_after_ms: float = param(
        300.0, "no complete scan for this long marks the lidar stale", "ms", min=50, max=10000
    )
    read_timeout_s: float = param(
        1.0, "no byte for this long while scanning (or a bring-up answer missing this long): "
        "reopen the port and repeat the bring-up", "s", min=0.1, max=60,
    )
    reconnect_min_s: float = param(0.2, "first reconnect delay after a failure", "s", min=0.01,
                                   max=60)
    reconnect_max_s: float = param(3.0, "longest reconnect delay (doubles up to it)", "s",
                                   min=0.01, max=600)
    write_timeout_ms: float = param(
        50.0, "longest one write may block at shutdown (STOP, PWM 0); a write that does not "
        "finish is skipped and the daemon exits non-zero, naming it", "ms", min=5, max=500,
    )


# --------------------------------------------------------------------------------------------
# Simulator


@dataclass(frozen=True)
class SimParams:
    """The simulated world behind the emulators (noise no kinder than the real robot)."""

    map_azimuth_deg: float = param(
        0.0, "compass heading of map-up in the simulated world", "deg", min=0, max=360
    )
    time_scale: float = param(1.0, "simulated seconds per wall-clock second (emulators)",
                              min=0.01, max=100)
    physics_step_s: float = param(0.005, "longest physics integration step", "s", min=0.0005,
                                  max=0.02)
    max_wheel_speed_dps: float = param(
        600.0, "wheel rotation speed at motor power 90 (about 0.82 m/s), also the @V limit",
        "deg/s", min=10, max=3000,
    )
    left_power_scale: float = param(
        1.09, "the board scales the left wheel's @M power by this (the firmware's asymmetry)",
        min=0.5, max=2,
    )
    motor_time_constant_s: float = param(
        0.12, "first-order response of a wheel's speed to its motor command", "s", min=0,
        max=2,
    )
    brake_time_constant_s: float = param(
        0.05, "wheel speed decay when @D cuts the motors", "s", min=0, max=2
    )
    laziness_time_constant_s: float = param(
        0.05, "velocity regulator (@V) time constant per unit of laziness (@L, default 7)",
        "s", min=0, max=1,
    )
    stop_ramp_s: float = param(0.4, "@S ramps both wheels linearly to zero in this time", "s",
                               min=0, max=0.5)
    azimuth_gain_power_per_deg: float = param(
        0.8, "@A steering: power difference per degree of compass heading error",
        "power/deg", min=0, max=10,
    )
    azimuth_max_correction_power: float = param(
        40.0, "@A steering: largest power added to / taken from a wheel", "power", min=0,
        max=90,
    )
    wheel_scale_error_frac: float = param(
        0.02, "σ of the constant travel scale error of both wheels (true perimeter vs the "
        "odometry's), drawn once per world", min=0, max=0.5,
    )
    wheel_mismatch_frac: float = param(
        0.004, "σ of each wheel's own extra scale error (makes straight drives curve), drawn "
        "once per world", min=0, max=0.5,
    )
    wheel_travel_noise_frac: float = param(
        0.02, "σ of random travel error over 1 m of travel (grows with √distance)",
        min=0, max=0.5,
    )
    heading_noise_deg: float = param(
        0.5, "σ of random heading error over 1 m of travel (grows with √distance)", "deg",
        min=0, max=45,
    )
    turn_slip_bias_frac: float = param(
        0.02, "fraction of the wheels' differential (turning) travel lost to slip", min=0,
        max=0.5,
    )
    turn_slip_noise_frac: float = param(
        0.01, "σ of slip noise over 1 m of differential wheel travel (grows with √distance; "
        "0.01 ≈ 3° per turn in place)", min=0, max=1,
    )
    compass_noise_deg: float = param(3.0, "σ of the compass reading", "deg", min=0, max=90)
    compass_disturbances: int = param(
        3, "local magnetic disturbances placed at random when the scenario gives none",
        min=0, max=100,
    )
    compass_disturbance_deg: float = param(
        20.0, "largest offset of a random magnetic disturbance (sign random)", "deg", min=0,
        max=180,
    )
    compass_disturbance_radius_mm: float = param(
        1500.0, "radius of a random magnetic disturbance (full offset inside half of it)",
        "mm", min=10, max=100000,
    )
    accel_noise_mps2: float = param(0.3, "σ of each accelerometer axis", "m/s²", min=0,
                                    max=20)
    gyro_noise_dps: float = param(1.0, "σ of each gyroscope axis", "deg/s", min=0, max=100)
    ir_angles_deg: list[float] = param(
        [-40.0, 0.0, 40.0], "directions of the infrared sensors D1, D2, D3",
        "deg clockwise from front",
    )
    ir_mount_mm: float = param(200.0, "the infrared sensors sit this far from the axle centre",
                               "mm", min=0, max=2000)
    ir_noise_adc: float = param(4.0, "σ of an infrared reading", "ADC counts", min=0, max=200)
    cube_raw: int = param(60, "raw ADC of the payload sensor (60 = no payload)", min=0,
                          max=1023)
    board_clock_start_us: int = param(
        0, "board micros() at simulated time 0 (set near 4294967295 to test the wrap)", "µs",
        min=0, max=4294967295,
    )
    lidar_rate_hz: float = param(10.0, "lidar revolutions per second", "Hz", min=1, max=20)
    lidar_samples_per_rev: int = param(400, "lidar samples in one revolution", min=8, max=720)
    lidar_angle_jitter_deg: float = param(0.05, "σ of a sample's angle around its nominal one",
                                          "deg", min=0, max=5)
    lidar_range_noise_frac: float = param(
        0.01, "σ of a range reading as a fraction of the range, up to lidar_far_mm", min=0,
        max=0.5,
    )
    lidar_far_mm: float = param(3000.0, "beyond this range the far noise applies", "mm",
                                min=0, max=100000)
    lidar_range_noise_far_frac: float = param(
        0.02, "σ of a range reading as a fraction of the range, beyond lidar_far_mm", min=0,
        max=0.5,
    )
    lidar_dropout_frac: float = param(0.02, "fraction of samples randomly lost (range 0)",
                                      min=0, max=0.9)
    lidar_max_range_mm: float = param(8000.0, "farther than this: no return (range 0)", "mm",
                                      min=100, max=100000)
    lidar_min_range_mm: float = param(150.0, "nearer than this: no return (range 0)", "mm",
                                      min=0, max=5000)
    lidar_glass_no_return_frac: float = param(
        0.3, "a beam meeting a glass doorway returns nothing with this probability, else it "
        "passes through", min=0, max=1,
    )
    lidar_motion_skew: bool = param(
        True, "each sample is taken at its own time's pose (a moving robot skews its scans, "
        "as the real one does); false: every sample of a batch from the pose when it is sent"
    )
    person_radius_mm: float = param(250.0, "radius of a simulated walking person", "mm",
                                    min=50, max=2000)


# --------------------------------------------------------------------------------------------
# Localization


@dataclass(frozen=True)
class OdometryParams:
    """Wheel odometry from the base board's tick counters (mikes.odometry)."""

    max_jump_ticks: int = param(
        1000, "a counter change larger than this in one status line is a counter reset, not "
        "motion (pose kept)", "ticks", min=1, max=1000000,
    )
    # --- self-calibration from the localizer's pinned fixes (mikes.mcl.calibration)
    calibration: bool = param(
        True, "learn the odometry's travel scale, heading drift per metre and turn scale from "
        "the localizer's fixes at both ends of a stretch, and correct the increments the "
        "filter's predict receives")
    calibration_scale: float = param(
        1.0, "prior travel scale: true travel / odometry travel (a learned figure can be put "
        "here)", min=0.5, max=1.5)
    calibration_scale_sigma: float = param(
        0.03, "σ of the prior travel scale", min=1e-5, max=0.5)
    calibration_max_scale_error: float = param(
        0.1, "the learned scales stay within 1 ± this of the prior", min=0.001, max=0.5)
    calibration_drift_sigma_deg_per_m: float = param(
        1.0, "σ of the prior heading drift per metre of straight travel (wheel mismatch)",
        "deg/m", min=1e-4, max=20)
    calibration_max_drift_deg_per_m: float = param(
        5.0, "the learned heading drift stays within ± this", "deg/m", min=0.01, max=45)
    calibration_turn_scale_sigma: float = param(
        0.03, "σ of the prior turn scale (true turn / odometry turn; wheel slip)", min=1e-5,
        max=0.5)
    calibration_pin_sigma_mm: float = param(
        40.0, "a fix pins a stretch's end when localized with a position σ along the stretch "
        "below this", "mm", min=1, max=1000)
    calibration_pin_deg: float = param(
        2.0, "…and a heading spread below this", "deg", min=0.01, max=45)
    calibration_pin_updates: int = param(
        3, "a stretch ends at the N-th pinned update in a row (the first ones after a "
        "featureless stretch still lag toward the odometry)", min=1, max=100)
    calibration_min_stretch_mm: float = param(
        2000.0, "a stretch is used once the robot travelled at least this between its pinned "
        "ends", "mm", min=100, max=100000)
    calibration_max_stretch_mm: float = param(
        40000.0, "a stretch longer than this without a pinned end is dropped", "mm", min=1000,
        max=1000000)
    calibration_fix_floor_mm: float = param(
        20.0, "least position σ of a pinned fix (the filter's spread is no truth)", "mm",
        min=0, max=1000)
    calibration_travel_noise_frac: float = param(
        0.02, "σ of the odometry's random travel error over 1 m (grows with √distance)",
        min=0, max=0.5)
    calibration_heading_noise_deg: float = param(
        0.5, "σ of the odometry's random heading error over 1 m (grows with √distance)", "deg",
        min=0, max=45)
    calibration_scale_drift_per_km: float = param(
        0.005, "σ by which the true scale may change over 1 km (tyres, load): keeps learning",
        min=0, max=0.5)
    calibration_jump_mm: float = param(
        500.0, "a stretch is dropped when an estimate moved farther than this from the last "
        "one moved by the odometry (a kidnapping, a recovery, a jump)", "mm", min=10,
        max=100000)
    calibration_gate_chi2: float = param(
        16.3, "a stretch whose misfit (Mahalanobis², 3 dof) exceeds this is rejected as a "
        "wrong fix (16.3: 0.1 % of the right ones)", min=1, max=1000)



@dataclass(frozen=True)
class MclParams:
    """Monte Carlo localization (Probabilistic Robotics, ch. 8)."""

    particles_max: int = param(20000, "most particles (global localization)", min=10,
                               max=1000000)
    particles_min: int = param(2000, "fewest particles (KLD sampling lower bound)", min=10,
                               max=1000000)
    particles_min_unlocalized: int = param(
        10000, "fewest particles while not localized (several hypotheses must survive)",
        min=10, max=1000000,
    )
    beams: int = param(60, "lidar beams used per update, spread evenly over valid beams",
                       min=1, max=720)
    compass_map_azimuth_deg: float = param(
        0.0, "compass heading of map-up (what the compass reads when the robot faces +y)", "deg",
        min=0, max=360,
    )
    # --- motion model (Probabilistic Robotics table 5.6, sample_motion_model_odometry)
    rotation_noise_from_rotation: float = param(
        0.02, "alpha1: variance of each rotation per squared rotation", "rad²/rad²", min=0,
        max=10,
    )
    rotation_noise_from_translation: float = param(
        0.002, "alpha2: variance of each rotation per squared translation", "rad²/m²", min=0,
        max=10,
    )
    translation_noise_from_translation: float = param(
        0.01, "alpha3: variance of the translation per squared translation", "m²/m²", min=0,
        max=10,
    )
    translation_noise_from_rotation: float = param(
        0.002, "alpha4: variance of the translation per squared rotation", "m²/rad²", min=0,
        max=10,
    )
    # --- sensor model
    sensor_model: Literal["likelihood_field", "beam"] = param(
        "likelihood_field", "likelihood_field (distance-field lookups, fast) or beam (ray cast "
        "per particle and beam, slow: small particle counts only)"
    )
    range_min_mm: float = param(150.0, "shorter readings are ignored (the robot's own body)",
                                "mm", min=0, max=100000)
    range_max_mm: float = param(
        8000.0, "the lidar's maximum range; readings at or beyond it are max-range readings",
        "mm", min=100, max=100000,
    )
    hit_sigma_mm: float = param(
        40.0, "standard deviation of a beam endpoint around the nearest wall at zero range "
        "(hit component)", "mm", min=1, max=5000,
    )
    hit_sigma_range_frac: float = param(
        0.01, "the hit sigma grows with the range: sqrt(hit_sigma² + (frac·range)²)", min=0,
        max=1,
    )
    sigma_class_edges_mm: list[float] = param(
        [1500.0, 3000.0, 5000.0], "beams are grouped by range at these edges; each group "
        "uses the hit sigma of its longest range", "mm",
    )
    global_sigma_scale: float = param(
        6.0, "while not localized the hit sigmas are this many times larger (sparse particles "
        "are never exactly at the robot)", min=1, max=100,
    )
    global_cell_factor: int = param(
        4, "while not localized the likelihood field's cells are this many times larger (its "
        "wider sigmas need no finer ones; 1/factor² of the fine level's memory)", min=1,
        max=16,
    )
    z_hit: float = param(0.5, "mixture weight of the hit component (endpoint near a wall)",
                         min=0, max=1)
    z_random: float = param(
        0.5, "mixture weight of the random component (people, clutter, unmapped things)",
        min=0, max=1,
    )
    z_max: float = param(
        0.05, "mixture weight of max-range readings (beam model only; the likelihood field "
        "drops them)", min=0, max=1,
    )
    z_short: float = param(0.1, "mixture weight of unexpectedly short readings (beam model)",
                           min=0, max=1)
    behind_wall_factor: float = param(
        0.1, "an endpoint beyond a solid wall (outside the corridor, farther than 2 hit sigmas "
        "from any wall) is this times as likely as a random reading; 1 switches it off", min=0,
        max=1,
    )
    scan_latency_s: float = param(
        0.0, "time from a scan's last sample to its time stamp (de-skewing moving scans; 0 in "
        "the simulator, a few ms of USB latency on the robot)",
        "s", min=0, max=1,
    )
    deskew: bool = param(True, "de-skew each scan with the odometry's motion during it")
    coarse_beams: int = param(
        0, "of an update's beams (and, in proportion, of its no-return beams), how many weigh "
        "the cloud while the filter runs the coarse model (unsure: up to 10 000 particles), "
        "spread evenly and their sum scaled up to all; 0: all (the default: at 30, 6.1.4 on "
        "the lab's map, seeds 8101-8150, had 878 steps localized wrong after the kidnapping "
        "against 190 with all beams)", min=0, max=720,
    )
    no_return_beams: int = param(
        20, "beams without a return (none, or beyond range_max) used per update as negative "
        "information, spread evenly; 0 switches it off", min=0, max=720,
    )
    no_return_probes_mm: list[float] = param(
        [1500.0, 3500.0, 6500.0], "points along a beam without a return that are checked: "
        "one beyond a solid wall means the beam should have hit that wall", "mm",
    )
    no_return_weight: float = param(
        0.1, "chance that a beam which should hit a solid wall returns nothing (dropouts, "
        "dark or shiny surfaces)", min=0.0001, max=1,
    )
    glass_room_depth_mm: float = param(
        8000.0, "behind a glass doorway, endpoints this far from its segment count as seen "
        "through the glass (not beyond a solid wall)", "mm", min=0, max=100000,
    )
    likelihood_exponent: float = param(
        0.5, "each scan's log-likelihood is multiplied by this (beams are not independent)",
        min=0.001, max=1,
    )
    min_ess_fraction: float = param(
        0.01, "a scan's likelihood is tempered (raised to a power below 1) when it would leave "
        "fewer than this fraction of the particles effectively weighted (0: never)", min=0,
        max=1,
    )
    # --- compass
    compass_enabled: bool = param(True, "use the compass at initialisation and in every update")
    compass_sigma_deg: float = param(6.0, "compass noise (standard deviation)", "deg", min=0.1,
                                     max=180)
    compass_outlier_weight: float = param(
        0.3, "mixture weight of a disturbed reading (uniform over the circle)", min=0, max=1
    )
    compass_update_exponent: float = param(
        0.05, "weight of one compass reading in an update (readings are strongly correlated); "
        "initialisation uses 1", min=0, max=1,
    )
    # --- filter
    update_min_travel_mm: float = param(
        20.0, "update only after this much travel (or the turn below) since the last update",
        "mm", min=0, max=10000,
    )
    update_min_turn_deg: float = param(2.0, "update only after this much turn (or the travel "
                                       "above)", "deg", min=0, max=360)
    update_min_travel_localized_mm: float = param(
        100.0, "while localized (the last update's estimate): update only after this much "
        "travel (or the turn below); tracking needs fewer updates than finding the place",
        "mm", min=0, max=10000,
    )
    update_min_turn_localized_deg: float = param(
        5.0, "while localized: update only after this much turn (or the travel above)", "deg",
        min=0, max=360,
    )
    resample_ess_ratio: float = param(
        0.5, "resample when the effective sample size falls below this fraction of N", min=0,
        max=1,
    )
    roughening_mm: float = param(
        20.0, "after resampling each particle is jittered by this (standard deviation in x "
        "and y; × global_sigma_scale while not localized): copies spread even without motion",
        "mm", min=0, max=10000,
    )
    roughening_deg: float = param(0.3, "…and by this in heading (same scaling)", "deg", min=0,
                                  max=180)
    augmented: bool = param(True, "augmented MCL: inject random particles when the "
                            "measurement likelihood drops (kidnapping)")
    alpha_slow: float = param(0.002, "augmented MCL: smoothing of the long-term likelihood "
                              "average", min=0, max=1)
    alpha_fast: float = param(0.1, "augmented MCL: smoothing of the short-term likelihood "
                              "average", min=0, max=1)
    injection_max_fraction: float = param(
        0.25, "at most this fraction of particles is replaced by random ones per resampling",
        min=0, max=1,
    )
    respread_drop: float = param(
        0.35, "a kidnapping: while localized, the held place's share of explained beams falls "
        "this far below its own recent level on respread_confirm updates in a row; the cloud is "
        "then re-spread like a global start (particles_max, headings from the compass), the "
        "place's particles_min kept (a person or a box drops the share partly and briefly: 0 "
        "turns the test off)", min=0, max=1,
    )
    respread_confirm: int = param(
        2, "updates in a row the held place's share must stay respread_drop below its level "
        "before the cloud is re-spread", min=1, max=100,
    )
    kld_epsilon: float = param(0.03, "KLD sampling: allowed error between sample and true "
                               "posterior", min=0.001, max=1)
    kld_z: float = param(2.33, "KLD sampling: upper standard normal quantile (2.33 = 0.99)",
                         min=0.1, max=10)
    kld_bin_mm: float = param(250.0, "KLD sampling: bin side in x and y", "mm", min=10,
                              max=10000)
    kld_bin_deg: float = param(10.0, "KLD sampling: bin size in heading", "deg", min=1,
                               max=180)
    init_spread_mm: float = param(300.0, "init_pose: standard deviation in x and y", "mm",
                                  min=0, max=100000)
    init_spread_deg: float = param(10.0, "init_pose: standard deviation in heading", "deg",
                                   min=0, max=180)
    # --- estimate
    cluster_cell_mm: float = param(500.0, "clustering grid cell in x and y", "mm", min=10,
                                   max=10000)
    cluster_cell_deg: float = param(30.0, "clustering grid cell in heading", "deg", min=1,
                                    max=180)
    cluster_radius_mm: float = param(
        750.0, "particles this close to a hypothesis peak belong to it", "mm", min=10,
        max=100000,
    )
    cluster_radius_deg: float = param(30.0, "…and this close in heading", "deg", min=1,
                                      max=180)
    localized_min_weight: float = param(
        0.9, "localized when the strongest cluster holds at least this fraction of the weight",
        min=0, max=1,
    )
    fine_max_spread_mm: float = param(
        300.0, "the sharp (not global) sensor model is used once the strongest cluster holds "
        "localized_min_weight and its position spread is below this", "mm", min=1,
        max=100000,
    )
    fine_rival_min_weight: float = param(
        0.01, "…and, to switch from the coarse model, no second hypothesis holds this share of "
        "the weight while explaining commit_min_inliers of the scan (a look-alike is decided by "
        "the scans, not by the sharp model favouring the hypothesis with more particles)",
        min=0, max=1,
    )
    rival_min_weight: float = param(
        0.001, "a hypothesis with this share of the weight, farther than jump_gate_mm from the "
        "strongest, explaining commit_min_inliers of the scan becomes a rival (mcl/rivals.py): "
        "while one lives the sharp model is not entered (nothing is localized or committed)",
        min=0, max=1,
    )
    rival_drop_llr: float = param(
        4.6, "a rival is dropped once the scans favour the strongest place over it by this log "
        "likelihood ratio (summed over updates, likelihood_exponent applied; 4.6: 100 to 1)",
        min=0, max=1000,
    )
    rival_takeover: bool = param(
        False, "the scans' verdict acts both ways: a rival they favour over the strongest place "
        "by rival_drop_llr takes its particles and becomes the strongest place (the loser stays "
        "a rival, its evidence started over); off, only rivals are dropped")
    rival_takeover_z: float = param(
        3.0, "…and by this many times the spread of that evidence (the root of its updates' "
        "summed squares: two places that fit alike trade ratios that random-walk)", min=0,
        max=100)
    rival_drop_z: float = param(
        0.0, "…and a rival is dropped only once that evidence is also this many times its "
        "spread (as rival_takeover_z's; 0: rival_drop_llr alone)", min=0,
        max=100)
    rival_keep_particles: int = param(
        200, "each rival keeps at least this many particles through resampling (so the weight "
        "can move to it when a scan prefers it)", min=0, max=1000000,
    )
    rivals_max: int = param(4, "most rivals kept at once", min=0, max=100)
    commit_margin_llr: float = param(
        0.0, "committing to a place (see commit_min_inliers) also wants each of those updates to "
        "favour it by this log likelihood ratio (likelihood_exponent applied) over the best place "
        "probed along and across its corridor; a place that comes closer becomes a rival",
        min=-1000, max=1000,
    )
    lookalike_test: Literal["off", "after_kidnap", "always"] = param(
        "after_kidnap", "test a commitment against the map's far look-alikes of the place "
        "(mcl/lookalike.py: translated copies of its corridor 3 m away and farther, off the "
        "rivals' probe lines and beyond the lidar's range): "
        "after_kidnap, once the filter has held a place (a kidnapping or a re-spread); always, "
        "also the first one after a global start; off")
    lookalike_margin_llr: float = param(
        0.0, "a far look-alike whose fit of the scan comes within this log likelihood ratio "
        "(likelihood_exponent applied) of the committed place's becomes a rival, and nothing is "
        "committed until the scans tell the two apart", min=-1000, max=1000,
    )
    commit_max_compass_deg: float = param(
        60.0, "a commitment (the first place, a far jump, a re-find) is refused while the compass "
        "reading points more than this away from the place's heading, and random particles are "
        "injected (a turned copy of the place: one reading's weight in an update is small, so "
        "the scans outvote it; readings are disturbed by up to tens of degrees; 180: never)",
        "deg", min=0, max=180,
    )
    localized_max_spread_mm: float = param(
        120.0, "…and its position's standard deviation along its least certain direction (the "
        "covariance's major axis) is below this (120: four sigmas inside half a metre)", "mm",
        min=1,
        max=100000,
    )
    localized_max_spread_deg: float = param(5.0, "…and its heading spread is below this",
                                            "deg", min=0.1, max=180)
    localized_min_inliers: float = param(
        0.5, "…and at least this share of the scan's beams end within two hit sigmas of a wall "
        "seen from it (a look-alike place explains fewer)", min=0, max=1,
    )
    jump_gate_mm: float = param(
        1000.0, "a strongest hypothesis farther than this from the chosen one is taken only "
        "after jump_gate_confirm consistent updates (0: the gate is off)", "mm", min=0,
        max=1000000,
    )
    jump_gate_confirm: int = param(
        5, "updates in a row a far hypothesis must stay the strongest before it is taken",
        min=1, max=1000,
    )
    commit_min_inliers: float = param(
        0.8, "committing to a place (the first after a uniform start, or a far jump) wants each "
        "of those updates to explain this share of the scan there (being localized at a place "
        "already held wants localized_min_inliers)", min=0, max=1,
    )

    def __post_init__(self) -> None:
        if self.particles_min > self.particles_max:
            raise ValueError(f"mcl.particles_min ({self.particles_min}) is above "
                             f"mcl.particles_max ({self.particles_max})")
        if self.range_min_mm >= self.range_max_mm:
            raise ValueError("mcl.range_min_mm must be below mcl.range_max_mm")
        if self.z_hit + self.z_random <= 0:
            raise ValueError("mcl.z_hit + mcl.z_random must be positive")


# --------------------------------------------------------------------------------------------
# Navigation


@dataclass(frozen=True)
class PlannerParams:
    """A* on the occupancy grid."""

    wall_cost_weight: float = param(
        1.0, "extra cost per cell for passing near walls (0 = shortest path)", min=0, max=1000
    )
    replan_distance_mm: float = param(
        750.0, "replan when the robot is farther than this from its path", "mm", min=50,
        max=100000,
    )
    wall_cost_distance_mm: float = param(
        1000.0, "the wall-proximity cost falls from full at a wall to zero at this distance",
        "mm", min=0, max=100000,
    )
    snap_radius_mm: float = param(
        1000.0, "a start or goal in a blocked cell moves to the nearest free cell this close",
        "mm", min=0, max=100000,
    )
    landmarks: int = param(
        24, "extra ALT landmarks (farthest-point sampled by path length) besides the doors' goal "
        "points",
        min=0, max=256,
    )
    tight_cost: float = param(
        4.0, "extra cost per cell for a tight cell: one the walls' inflation blocks although the "
        "robot's centre there is tight_clearance_mm from every mapped wall (a gap beside an "
        "unmapped box in a narrow corridor stays open; 0: tight cells are never used)", min=0,
        max=1000,
    )
    tight_clearance_mm: float = param(
        300.0, "… that distance (the robot's radius and a margin)", "mm", min=0, max=10000,
    )


@dataclass(frozen=True)
class FollowerParams:
    """Path following ("ride")."""

    lookahead_mm: float = param(600.0, "look-ahead distance along the path", "mm", min=10,
                                max=10000)
    goal_tolerance_mm: float = param(150.0, "arrived when this close to the goal point", "mm",
                                     min=10, max=2000)
    stop_lead_mm: float = param(
        15.0, "… and the goal point is at most this far ahead along the heading (the run-out of "
        "the stop at the slow-down's speed; a goal passed or beside the robot counts at once)",
        "mm", min=0, max=2000,
    )
    stop_settle_s: float = param(
        2.0, "within goal_tolerance_mm but the point still more than stop_lead_mm ahead for this "
        "long (the last centimetres do not come at the creep speed): arrived there", "s",
        min=0, max=60,
    )
    search_back_mm: float = param(
        300.0, "the closest path point is searched from this far behind the last one", "mm",
        min=0, max=100000,
    )
    search_ahead_mm: float = param(
        2000.0, "… to this far ahead of it (a path that passes a place twice is not confused)",
        "mm", min=10, max=100000,
    )
    progress_mm: float = param(
        100.0, "the remaining path must shrink by this much to count as progress", "mm",
        min=1, max=10000,
    )
    no_progress_s: float = param(
        10.0, "no progress for this long → ask for a new path", "s", min=0.1, max=3600
    )
    max_replans: int = param(
        3, "give up (failed) after this many no-progress replans in a row", min=0, max=1000
    )
    progress_reset_mm: float = param(
        1000.0, "this much progress since the last replan resets the no-progress count", "mm",
        min=1, max=100000,
    )
    slow_down_mm: float = param(
        700.0, "closer than this to the goal the speed falls in proportion to the distance",
        "mm", min=0, max=10000,
    )
    min_speed_scale: float = param(
        0.15, "the slow-down near the goal never goes below this fraction of the speed",
        min=0, max=1,
    )
    arrival_check: bool = param(
        True, "at the last goal, confirm the place from the scan before reporting arrived "
        "(otherwise: arrived, unconfirmed)"
    )
    arrival_search_mm: float = param(
        1500.0, "the scan is matched with the pose shifted along the door's wall this far either "
        "way", "mm", min=100, max=10000,
    )
    arrival_sigma_mm: float = param(
        100.0, "confirmed when the scan fixes the place along the corridor this sharply "
        "(standard deviation) and the localizer's along-corridor spread is below it too", "mm",
        min=1, max=10000,
    )
    arrival_offset_mm: float = param(
        120.0, "… and the scan's place is this close to the believed one", "mm", min=1,
        max=10000,
    )
    arrival_wait_s: float = param(
        3.0, "standing at the goal, wait this long for a confirming scan before reporting "
        "arrived, unconfirmed", "s", min=0, max=600,
    )
    arrival_track: bool = param(
        True, "where the scan at the door cannot confirm it, confirm by the track: the position "
        "along the corridor carried by odometry from the last place on the way that pinned it"
    )
    arrival_track_bound_mm: float = param(
        300.0, "confirmed by the track when the bound on the distance from the door point is "
        "below this (along the corridor: the carried place's distance plus its error bound; "
        "across: the believed one plus two σ of the localizer)", "mm", min=1, max=10000,
    )
    arrival_track_steer_mm: float = param(
        3000.0, "within this distance of the last goal, facing along its corridor, steer by the "
        "track's place along the corridor where it is surer than the localizer's (0: never)",
        "mm", min=0, max=100000,
    )
    arrival_look_mm: float = param(
        10000.0, "a door that neither the scan nor the track confirms: drive once to the nearest "
        "place along its corridor, at most this far, from which the map predicts a scan that "
        "fixes the position along it, then back (0: never)", "mm", min=0, max=100000,
    )
    arrival_odometry_scale_frac: float = param(
        0.04, "bound on the odometry's travel-scale error (fraction of the distance driven; "
        "systematic: a wrong wheel perimeter) that the track takes as true; 0.04 is two σ of "
        "the simulator's uncalibrated wheels", min=0, max=1,
    )
    arrival_odometry_noise_frac: float = param(
        0.02, "σ of the odometry's random travel error over 1 m (grows with √distance), taken "
        "twice into the track's bound", min=0, max=1,
    )


@dataclass(frozen=True)
class ObstacleParams:
    """Temporary obstacles: lidar returns that match no mapped wall."""

    enabled: bool = param(True, "mark unmapped lidar returns as temporary obstacles")
    match_distance_mm: float = param(
        300.0, "a return farther than this from every mapped wall is an unmapped obstacle",
        "mm", min=10, max=10000,
    )
    match_distance_per_m: float = param(
        50.0, "the match distance grows by this per metre of range (heading errors move far "
        "returns more)", "mm/m", min=0, max=10000,
    )
    hold_s: float = param(
        5.0, "an obstacle cell stays blocked this long after it was last seen", "s", min=0,
        max=3600,
    )
    max_range_mm: float = param(
        3000.0, "only returns this close mark obstacles (and clear the cells before them)",
        "mm", min=100, max=100000,
    )
    min_range_mm: float = param(60.0, "returns shorter than this are ignored", "mm", min=0,
                                max=1000)
    clear_free_space: bool = param(
        True, "cells a beam passed through are cleared at once (people walk on)"
    )
    check_ahead_mm: float = param(
        4000.0, "the path this far ahead of the robot is checked for temporary obstacles", "mm",
        min=100, max=100000,
    )
    replan_interval_s: float = param(
        1.0, "replans for a blocked path come at most this often", "s", min=0, max=60
    )
    max_detour_mm: float = param(
        10000.0, "a way around temporary obstacles longer than the way through them by more "
        "than this is not taken: the robot waits for them to go (until no progress)", "mm",
        min=0, max=1000000,
    )
    clearance_mm: float = param(
        50.0, "the planner keeps the robot's centre this much beyond its radius from an unmapped "
        "return (the driver's own stop and side distances do the rest)", "mm", min=0, max=2000,
    )
    learn_max_sigma_mm: float = param(
        100.0, "scans mark or clear cells only while the localizer is localized with a position "
        "standard deviation (along its worst direction) below this", "mm", min=1, max=100000,
    )
    learn_max_spread_deg: float = param(
        3.0, "… and a heading spread below this", "deg", min=0.1, max=180,
    )
    learn_max_along_mm: float = param(
        1200.0, "a localized estimate sure across (learn_max_sigma_mm) and in heading but not "
        "along a corridor still marks and clears cells, a return counting as unmapped only if it "
        "matches no wall anywhere within its two σ along, while those are below this (0: never)",
        "mm", min=0, max=100000,
    )
    learn_min_weight: float = param(
        0.9, "… and its strongest hypothesis holds at least this fraction of the weight", min=0,
        max=1,
    )
    max_blocked_replans: int = param(
        20, "this many replans for a blocked path without getting 1 m closer to the goal (by "
        "the mapped walls) → failed, with the reason", min=1, max=10000,
    )


@dataclass(frozen=True)
class DriverParams:
    """Obstacle-avoiding driving ("steering")."""

    stop_distance_mm: float = param(
        150.0, "less free travel than this along the commanded arc (the body swept, measured "
        "from its edge; 150 ≈ 330 mm ahead of the lidar) → no forward motion, turn in place",
        "mm", min=10, max=5000,
    )
    command: Literal["velocity", "power"] = param(
        "velocity", "base-board command used: velocity (@V regulated) or power (@M open loop)"
    )
    slow_distance_mm: float = param(
        900.0, "free travel below this slows the robot (linearly down to the creep speed at "
        "the stop distance)", "mm", min=10, max=10000,
    )
    clearance_mm: float = param(
        20.0, "the swept body counts as touching a return closer than this to its edge", "mm",
        min=0, max=1000,
    )
    max_speed_mm_s: float = param(400.0, "cruising speed", "mm/s", min=10, max=1500)
    creep_speed_mm_s: float = param(
        60.0, "slowest forward speed (near obstacles and the goal)", "mm/s", min=1, max=1000
    )
    heading_gain_per_s: float = param(
        1.5, "arc turn rate per radian of heading error", "1/s", min=0, max=20
    )
    max_arc_rate_deg_s: float = param(
        45.0, "fastest turn while driving an arc (keeps it from over-turning)", "deg/s", min=1,
        max=720,
    )
    arc_max_error_deg: float = param(
        90.0, "heading errors up to this are driven as an arc, larger ones turn in place",
        "deg", min=1, max=180,
    )
    turn_exit_deg: float = param(
        30.0, "a turn in place ends when the heading error is below this", "deg", min=1, max=180
    )
    turn_rate_deg_s: float = param(60.0, "turn rate when turning in place", "deg/s", min=1,
                                   max=720)
    side_distance_mm: float = param(
        250.0, "a return closer than this to the body's side bends the path away from it",
        "mm", min=0, max=5000,
    )
    side_gain_per_m: float = param(
        1.5, "curvature added when a side return touches the body (falls linearly to 0 at "
        "side_distance_mm)", "1/m", min=0, max=100,
    )
    min_range_mm: float = param(60.0, "lidar returns shorter than this are ignored", "mm",
                                min=0, max=1000)
    block_wait_s: float = param(
        2.0, "blocked ahead: stand and wait this long (a person walks on) before turning in "
        "place toward the side with more room", "s", min=0, max=600,
    )
    reverse_gap_mm: float = param(
        100.0, "something this close to the body's front (a person walking into the robot) → "
        "back off", "mm", min=0, max=2000,
    )
    reverse_speed_mm_s: float = param(100.0, "speed backing off", "mm/s", min=10, max=1000)
    reverse_max_mm: float = param(
        400.0, "back off at most this far (the lidar does not see behind; the robot came that "
        "way) until it drives forward again", "mm", min=0, max=5000,
    )
    power_per_dps: float = param(
        0.15, "@M power per wheel degree per second (power 90 ≈ 600 deg/s)", "power·s/deg",
        min=0.001, max=10,
    )


# --------------------------------------------------------------------------------------------
# Daemon and views


@dataclass(frozen=True)
class SafetyParams:
    """When the driver must stop the motors. None of these can be switched off."""

    scan_max_age_ms: float = param(300.0, "newest lidar scan older than this → stop", "ms",
                                   min=50, max=5000)
    base_max_age_ms: float = param(
        250.0, "newest base-board status line older than this → stop", "ms", min=20, max=5000
    )
    check_period_ms: float = param(
        20.0, "the control thread's longest sleep while no data can go stale (it wakes on new "
        "data, and when the newest data goes stale)", "ms",
        min=5, max=100,
    )
    lost_max_s: float = param(
        0.5, "localization lost (not localized) for longer than this while driving → stop", "s",
        min=0, max=5,
    )


@dataclass(frozen=True)
class DaemonParams:
    """How the daemon starts its localizer and drives by keyboard."""

    localize_from: Literal["start_pose", "global"] = param(
        "start_pose", "initialise MCL around start_pose, or uniformly over the corridor (global)"
    )
    start_spread_mm: float = param(300.0, "position spread of the start_pose initialisation",
                                   "mm", min=1, max=100000)
    start_spread_deg: float = param(15.0, "heading spread of the start_pose initialisation",
                                    "deg", min=0.1, max=180)
    teleop_speed_dps: int = param(240, "keyboard forward/backward wheel speed",
                                  "deg/s of wheel rotation", min=10, max=999)
    teleop_turn_dps: int = param(120, "keyboard turn-in-place wheel speed",
                                 "deg/s of wheel rotation", min=10, max=999)
    wait_for_devices: bool = param(
        False, "a serial device that is missing or cannot be opened at start: wait for it "
        "(the service, started at boot before the USB devices) instead of exiting with status 2")
    trajectory_points: int = param(5000, "driven trajectory kept for the pictures (points)",
                                   min=10, max=1000000)


@dataclass(frozen=True)
class RenderParams:
    """PNG pictures of what the robot thinks."""

    output_dir: str | None = param(
        None, "directory the PNGs are written to (null: the per-user state folder's out/, "
        "~/.local/state/mikes/out, or /var/lib/mikes/out under systemd's StateDirectory)",
        nonempty=True)
    period_s: float = param(
        5.0, "write all three pictures this often for whoever reads the files (the web page "
        "has the map drawn when it asks for it; unchanged data is never drawn again)", "s",
        min=0.05, max=3600)
    max_cpu_share: float = param(
        0.05, "largest share of one core the pictures may take: frames are spaced out to stay "
        "below it, so on a slow or busy computer the pictures come less often first", min=0.005,
        max=1.0)
    scale_px_per_m: float = param(20.0, "map picture scale", "px/m", min=1, max=500)


@dataclass(frozen=True)
class WebParams:
    """The web page and its JSON API."""

    enabled: bool = param(True, "serve the web page")
    host: str = param("127.0.0.1", "address to bind; 0.0.0.0 serves the whole network",
                      nonempty=True)
    port: int = param(8080, "TCP port (0: any free port, printed at start)", min=0,
                      max=65535)
    token: str = param(DEFAULT_TOKEN, "token commands must carry (header X-Mikes-Token); off "
                       "the loopback interface at least 16 characters and not this default "
                       "(`mikes config token` makes one)", nonempty=True, secret=True)
    public_status: bool = param(True, "status and map picture readable without the token")
    open_stop: bool = param(
        True, "POST /api/stop works without the token (anyone may stop the robot)"
    )
    teleop_hold_ms: float = param(500.0, "a motion command from the page lasts this long "
                                  "unless repeated (the page repeats it while a button or key "
                                  "is held)", "ms", min=100, max=5000)
    commands_per_s: float = param(10.0, "commands (goals, teleop) each client may send per "
                                  "second on average; more get 429 (STOP is never limited)",
                                  "1/s", min=1, max=1000)
    command_burst: int = param(20, "commands a client may send at once before the rate "
                               "applies", min=1, max=10000)

    @property
    def teleop_repeat_ms(self) -> float:
        """How often the page repeats a held motion: three times per hold (a lost answer or
        two does not stop the robot, a lost connection does)."""
        return self.teleop_hold_ms / 3.0

    def __post_init__(self) -> None:
        if self.enabled:
            problem = serving_problem(self.host, self.token)
            if problem is not None:
                raise ValueError(problem)
        if self.commands_per_s < 1000.0 / self.teleop_repeat_ms:
            raise ValueError(f"web.commands_per_s ({self.commands_per_s:g}) is below the "
                             f"{1000.0 / self.teleop_repeat_ms:g} a second the page sends "
                             f"while driving by hand (3 per web.teleop_hold_ms)")


@dataclass(frozen=True)
class StartPose:
    """A pose in the map frame (the map file's world frame), as a person reads it."""

    x_mm: float = param(21500.0, "x in the map frame (default: the north corridor, between "
                        "I34 and I33ab, facing west)", "mm")
    y_mm: float = param(36630.0, "y in the map frame", "mm")
    heading_deg: float = param(270.0, "heading, clockwise from map up", "deg", min=-360, max=360)


@dataclass(frozen=True)
class Config:
    """The whole configuration (config/mikes.yaml)."""

    autostart: bool = param(
        True, "when started as `mikes autostart` (at boot), run only if this is true"
    )
    show_gui: bool = param(True, "write the PNG pictures (the old program's GUI windows)")
    print_all_logs_to_console: bool = param(False, "mirror every log line to the console")
    print_debug_logs: bool = param(False, "log at debug level")
    teleop: bool = param(False, "drive with the keyboard instead of the autopilot at start")
    sim: bool = param(False, "run against the built-in simulator instead of /dev/base, /dev/lidar")
    seed: int = param(1, "seed of every random generator (simulator, localizer)", min=0)
    log_dir: str | None = param(
        None, "directory of the per-run log files (null: the per-user state folder's logs/, "
        "~/.local/state/mikes/logs, or /var/lib/mikes/logs under systemd's StateDirectory)",
        nonempty=True)
    start_pose: StartPose = section(
        StartPose, "where the robot believes it starts before localization"
    )
    robot: RobotParams = section(RobotParams, "the robot's body")
    map: MapParams = section(MapParams, "the building map")
    base: BaseLinkParams = section(BaseLinkParams, "serial link to the Arduino base board")
    lidar: LidarLinkParams = section(LidarLinkParams, "serial link to the RPLidar A2")
    simulator: SimParams = section(SimParams, "the simulator (used when sim is true)")
    odometry: OdometryParams = section(OdometryParams, "wheel odometry")
    mcl: MclParams = section(MclParams, "Monte Carlo localization")
    planner: PlannerParams = section(PlannerParams, "A* planner")
    follower: FollowerParams = section(FollowerParams, "path follower")
    obstacles: ObstacleParams = section(ObstacleParams, "temporary (unmapped) obstacles")
    driver: DriverParams = section(DriverParams, "obstacle-avoiding driver")
    safety: SafetyParams = section(SafetyParams, "safety stop thresholds")
    daemon: DaemonParams = section(DaemonParams, "daemon start-up and keyboard driving")
    render: RenderParams = section(RenderParams, "PNG pictures")
    web: WebParams = section(WebParams, "web page and JSON API")
