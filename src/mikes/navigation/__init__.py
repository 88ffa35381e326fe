"""Navigation: the A* planner, temporary obstacles, the path follower, the driver, and the
:class:`~mikes.navigation.navigator.Navigator` that composes them (pure, steppable: explicit
poses, scans and timestamps; no threads)."""
