"""The stamps of any MCAP topic, ROS 2 bags included: ``stamps`` (the reader and its API), ``fields``
(where a stamp is: path rules, protobuf and JSON stamps), ``ros`` (ROS 2 and ROS 1 messages through
rosbags' type system), ``fast`` (stamps gathered at a fixed offset, without decoding each message)."""
