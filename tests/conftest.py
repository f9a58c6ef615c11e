import pytest

from tests.gcs.real_run import RealRun, fly_real_run


@pytest.fixture(scope="session")
def real_run(tmp_path_factory) -> RealRun:
    """The e2e suite's one shared real ``gcs run thesis_3quad --live`` flight (tests/gcs/real_run.py)."""
    return fly_real_run(tmp_path_factory.mktemp("real_run"))
