services:
  slip_detector: # the coordinator's container settings, its own command, health and node
    extends: { file: compose.yaml, service: coordinator }
    command: [qddhand, node, examples/slip_detector/slip.py:SlipDetector]
    healthcheck: { test: [CMD, qddhand, health, slip_detector] }
    volumes: [./examples:/home/qdd/examples:ro] # Docker: the node's code (project-relative)
    x-qddhand: !override
      barrier: true
      inputs: { finger/*/encoder: encoder }
      outputs: { slip/estimate: slip_estimate }
