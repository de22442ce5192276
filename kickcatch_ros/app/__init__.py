"""The application layer: the ``kickcatch`` command line and the jobs it runs.

Everything here may use everything else (the physics packages, the bag tools, the ROS
nodes and the launcher); nothing outside this package imports it. The actuators'
commands are registered from :data:`kickcatch_ros.actuators.ACTUATORS` (their ``cli``).
"""
