services:
  coordinator: { profiles: [off] } # replaced: the boards take commands from pd
  pd:
    extends: { file: compose.yaml, service: coordinator }
    command: [qddhand, node, examples/my_controller/pd.py:PDController, --name, pd]
    healthcheck: { test: [CMD, qddhand, health, pd] }
    volumes: [./examples:/home/qdd/examples:ro] # Docker: the node's code (project-relative)
    profiles: !reset []
    x-qddhand: !override
      barrier: true
      inputs: { finger/*/encoder: encoder }
      outputs: { finger/*/command: command }
