"""ROS tests: DDS kept on this machine in every test, one ROS domain per pytest-xdist worker.

ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST is set for the whole session (the node would set
it too; the test's own peer node needs it as well). Tests with real rclpy carry the `ros`
marker and skip, with the reason, only where rclpy is not installed; CI installs the
`ros` extra, so there they run. .ci/run runs them inside a network namespace with only lo.
"""

from __future__ import annotations

import os

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


@pytest.fixture(scope="session")
def domain_id() -> int:
    """A ROS domain of this worker's own: workers run at once, and two nodes of one domain
    would hear each other's topics."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    n = int(worker[2:]) if worker.startswith("gw") and worker[2:].isdigit() else 0
    return 40 + n % 60
