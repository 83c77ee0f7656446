# The graph overlay of qddhand.gym.HandEnv: the env's policy node in place of the
# coordinator. The env hosts the node in its own process (docs/how-to/train-a-policy.md);
# the launcher starts every other service of compose.yaml, serving episodes.
services:
  coordinator: { profiles: [off] } # replaced: the boards take commands from the policy
  policy:
    command: [qddhand, node, "qddhand.gym.policy:PolicyNode", --name, policy] # hosted by the env
    x-qddhand:
      barrier: true
      inputs:
        finger/*/encoder: encoder
        truth: truth # the reward's, and the observation's with privileged=True
      outputs:
        finger/*/command: command
