"""Logging: journald priority prefixes under systemd, timestamps on a terminal."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

SNIPPET = ("import logging; from slope_daemon.logsetup import setup_logging; setup_logging(); "
           "logging.getLogger('x').warning('hello')")


def _run(tmp_path: Path, journal: bool) -> str:
    err = tmp_path / "err.txt"
    with err.open("w") as fh:
        env = dict(os.environ)
        env.pop("JOURNAL_STREAM", None)
        if journal:
            st = os.fstat(fh.fileno())
            env["JOURNAL_STREAM"] = f"{st.st_dev}:{st.st_ino}"
        subprocess.run([sys.executable, "-c", SNIPPET], stderr=fh, env=env, check=True, timeout=60)
    return err.read_text().strip()


def test_journal_lines_carry_a_priority_and_no_timestamp(tmp_path: Path) -> None:
    assert _run(tmp_path, journal=True) == "<4>x: hello"


def test_terminal_lines_carry_a_timestamp(tmp_path: Path) -> None:
    line = _run(tmp_path, journal=False)
    assert line.endswith("WARNING x: hello") and line[:4].isdigit()
