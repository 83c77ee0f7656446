# The ROS 2 bridge (docs/how-to/use-with-ros2.md): an overlay that adds one node, which
# speaks rmw_zenoh's wire format on the stack's router: joint states, /tf and fingertips
# out, fingertip targets in (through the coordinator's control queryable, as `qddhand
# control` sends them). Needs the ros2 extra (pip install 'qddhand[ros2]').
#   qddhand run hold -f compose.yaml -f compose.ros2.yaml
services:
  ros2_bridge: # the coordinator's container settings, its own command, health and node
    extends: { file: compose.yaml, service: coordinator }
    command: [qddhand, node, "qddhand.recorder.ros2_bridge:Ros2Bridge"]
    healthcheck: { test: [CMD, qddhand, health, ros2_bridge] }
    x-qddhand: !override
      barrier: true
      inputs: { finger/*/encoder: encoder }
      params: { domain_id: 0, node_name: qddhand_bridge }
