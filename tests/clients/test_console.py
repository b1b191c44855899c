"""quadgrasp_client.console: commands whose output's reader went away end quietly."""

from __future__ import annotations

import subprocess
import sys

import pytest
from quadgrasp_client.console import EXIT_STDOUT_CLOSED, quiet_when_stdout_closes

from tests.conftest import ServiceProcess


def run_with_closed_stdout(*argv: str) -> subprocess.CompletedProcess[bytes]:
    """Run a command whose standard output's reader is gone before it writes anything (so
    every write fails with EPIPE, as after ``| head`` has read what it wanted)."""
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None
    proc.stdout.close()
    _, err = proc.communicate(timeout=120)
    return subprocess.CompletedProcess(argv, proc.returncode, b"", err)


def test_grasp_client_output_to_a_closed_pipe_ends_quietly(service: ServiceProcess) -> None:
    proc = run_with_closed_stdout(
        sys.executable, "-m", "quadgrasp_client.cli", "health", "--connect", service.endpoint
    )
    assert proc.returncode == EXIT_STDOUT_CLOSED == 141
    assert proc.stderr == b""


def test_a_broken_pipe_elsewhere_is_not_taken_for_standard_output() -> None:
    @quiet_when_stdout_closes
    def main() -> int:
        raise BrokenPipeError(32, "a child's pipe")

    # Standard output here is pytest's capture, not a closed pipe.
    with pytest.raises(BrokenPipeError, match="a child's pipe"):
        main()


def test_the_exit_code_of_main_is_kept() -> None:
    @quiet_when_stdout_closes
    def main(code: int) -> int:
        print("fine")
        return code

    assert main(3) == 3
