"""Benchmarks that print figures: ``mikes bench NAME``. Tests never assert timings.

Each benchmark is a module with ``add_arguments(parser)`` and ``run(args, config) -> int``.
"""

#: benchmark name → (module, one-line description)
BENCHMARKS: dict[str, tuple[str, str]] = {
    "lidar": ("mikes.bench.lidar", "RPLidar decode throughput, standard and express"),
    "mcl": ("mikes.bench.mcl", "MCL update time and particle·beam evaluations per second"),
    "plan": ("mikes.bench.plan", "A* planning times on the pavilion grid"),
    "daemon": ("mikes.bench.daemon", "scan-to-command latency and CPU use of the daemon"),
    "realdata": ("mikes.bench.realdata", "MCL on a real CARMEN laser log against its corrected "
                 "poses (optionally beside nav2's AMCL)"),
    "sim": ("mikes.sim.lockstep", "lockstep simulator speed, with and without the codecs"),
}
