"""The ROS side of segments: message definitions, segment-to-message mappings, generated message types."""
