# range_adapter for Nooploop LinkTrack through nlink_parser: its LinktrackNodeframe2 message
# holds nodes[] with each peer's id (uint8) and distance dis (float32, metres), and a header.
# Here the peers with LinkTrack ids 1, 2 and 3 are the supervisor's neighbours n1, n2, n3
# (config/default.yaml); put your modules' ids, in the order of neighbor_names.
#
#   ros2 run formation_keeper range_adapter --ros-args \
#       --params-file config/range_adapter_nlink.yaml
#
# Only the field mapping was tested (with a message package of the same shape built by
# test/test_range_adapter.py), not the driver itself. The key /**/range_adapter applies to a
# node named range_adapter in any namespace.
/**/range_adapter:
  ros__parameters:
    input_topic: /nlink_linktrack_nodeframe2
    input_type: nlink_parser/msg/LinktrackNodeframe2
    array_field: nodes
    id_field: id
    range_field: dis
    ids: ['1', '2', '3']        # quoted: ids are matched as text
    names: [n1, n2, n3]
    range_scale: 1.0            # dis is in metres
    frame_id: uwb_tag
