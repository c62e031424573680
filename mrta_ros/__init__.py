"""mrta_ros: real-time multi-robot task allocation (MRTAgent) for ROS 2 fleets."""
__version__ = "0.1.0"
