"""fleet on ROS 2's Zenoh middleware: rmw_zenoh's wire (keys, attachments, liveliness tokens) and its messages."""
