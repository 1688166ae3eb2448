"""The pure core: the paper's vehicle model in numpy.  No ROS, no CAN, no bags, no clock."""
