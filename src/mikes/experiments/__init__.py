"""The thesis's experiments (chapters 6–7), run headless and seeded: ``mikes experiment NAME``.

Each experiment is a module with ``add_arguments(parser)`` and ``run(args, config) -> int``; it
writes its PNGs to ``--out`` and prints its metrics as JSON on stdout.
"""

#: experiment name → (module, one-line description)
EXPERIMENTS: dict[str, tuple[str, str]] = {
    "6.1.1": ("mikes.experiments.simulated_motion", "odometry on a tick sequence (printout)"),
    "6.1.2": ("mikes.experiments.odometry_drift", "driving on odometry only: drift"),
    "6.1.3": ("mikes.experiments.mcl_static", "MCL without motion at several places"),
    "6.1.4": ("mikes.experiments.mcl_driving", "driving with MCL over seeded runs"),
    "6.2.1": ("mikes.experiments.astar_small", "A* on a small hand-made grid"),
    "6.2.2": ("mikes.experiments.astar_pavilion", "A* on the pavilion grid"),
    "6.2.3": ("mikes.experiments.navigation", "planning and driving over seeded deliveries"),
}
