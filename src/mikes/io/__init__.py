"""The serial links to the devices (base board, lidar), pseudo-terminals, and the port helpers
they share."""
