"""Pure wire codecs: bytes ↔ records for the base board and the RPLidar.

No ports, threads or clocks here: the links in :mod:`mikes.io` feed received chunks with their
host timestamps and send what the encoders return. The device-side halves (status formatter,
command parser, lidar answer encoders, request parser) serve the emulators in :mod:`mikes.sim`.
"""
