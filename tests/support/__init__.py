"""Helpers shared by the test modules (each module one kind), and the repository's root."""

from pathlib import Path

#: The repository's root.
REPO = Path(__file__).resolve().parents[2]

#: The loop's period on the FR3 [s] (1 kHz), for tests of the sampled law.
H = 1e-3
