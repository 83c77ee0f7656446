"""Values other than the defaults for the variables of compose.yaml that shape the topology,
shared by the test_compose_* modules."""

from __future__ import annotations

TOPOLOGY_ENV = {
    "QDD_SCENARIO": "hold",
    "QDD_CLOCK": "realtime",
    "QDD_HAND_ID": "h7",
    "QDD_PORT": "9123",
    "QDD_SEED": "5",
    "QDD_SET": "task.k_n_m=[200,200]",
    "QDD_UID": "1234",
    "QDD_GID": "2345",
}
