import pytest

from tests.gcs.recording.synth import write_synthetic_log


@pytest.fixture(scope="session")
def synth_log(tmp_path_factory):
    """A synthetic two-vehicle flight log with known tracking errors (written once)."""
    return write_synthetic_log(tmp_path_factory.mktemp("synth") / "flight.mcap")
