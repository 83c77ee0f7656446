site_name: qddhand
site_description: Zenoh-based distributed real-time control middleware for the impedance-controlled quasi-direct-drive robotic hand
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, navigation.top, content.code.copy, search.highlight]
hooks:
  - docs/hooks/reference.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [build/api-tree]
          options:
            show_source: false
            show_root_heading: true
            members_order: source
            docstring_style: sphinx
markdown_extensions:
  - admonition
  - pymdownx.details
  - pymdownx.superfences
  - tables
  - toc:
      permalink: true
      # GitHub's heading anchors, so that one link works on GitHub and on the site
      slugify: !!python/object/apply:pymdownx.slugs.slugify {kwds: {case: lower}}
exclude_docs: |
  hooks/
  deploy/
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: info
    unrecognized_links: info
nav:
  - Home: index.md
  - Tutorials:
      - First run: tutorials/first-run.md
      - First recording in Foxglove: tutorials/first-recording-in-foxglove.md
      - Write your own node: tutorials/write-a-node.md
      - Real boards over serial: tutorials/real-boards-over-serial.md
      - A study on Dask: tutorials/study-on-dask.md
  - How-to guides:
      - Run in realtime: how-to/run-realtime.md
      - Steer a running stack: how-to/operate-a-running-stack.md
      - Drive the stack from Python: how-to/drive-from-python.md
      - Train a policy (Gymnasium): how-to/train-a-policy.md
      - Several fingers and hands: how-to/several-hands-and-fingers.md
      - Docker Compose: how-to/docker-compose.md
      - Secure the bus: how-to/secure-profile.md
      - Several computers: how-to/several-hosts.md
      - Recordings: how-to/recordings-replay-export.md
      - Use with ROS 2: how-to/use-with-ros2.md
      - Batch studies: how-to/batch-studies.md
      - The real hand: how-to/the-real-hand.md
      - Reproduce the paper: how-to/reproduce-the-paper.md
      - Run the benchmarks: how-to/run-benchmarks.md
      - Deployment files: deployment.md
  - Reference:
      - Command line: reference/cli.md
      - Messages and keys: reference/messages.md
      - Configuration: reference/configuration.md
      - Python API: reference/api.md
      - The graph (x-qddhand): graph.md
      - Serial protocol: serial_protocol.md
      - Hand parameters: reference/hand-parameters.md
      - Dependencies: reference/dependencies.md
      - Benchmarks: benchmarks.md
  - Explanation:
      - Design: design.md
      - Clocks: explanation/clocks.md
      - Safety chain: explanation/safety-chain.md
      - Sessions and the wire: explanation/sessions-and-wire.md
