"""The fuzz target's harness runs without atheris: seeded random inputs through ``one_input`` (a smoke test;
the coverage-guided run is ``tests/fuzz/run``)."""

from __future__ import annotations

import random
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fuzz_decode import one_input

INPUTS = 400


def test_seeded_inputs_through_the_fuzz_target() -> None:
    rng = random.Random(8)
    for i in range(INPUTS):
        data = rng.randbytes(rng.randrange(1, 600))
        one_input(bytes([i & 1]) + data)  # half frame sessions, half log lines
