"""The web page for sending the robot to a room, and its JSON API (see :mod:`.server`)."""
