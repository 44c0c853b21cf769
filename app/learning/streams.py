"""The protocol's random numbers, keyed: one generator per (seed, purpose, index...).

The headless study (`study`) and the server (`app.services`) draw every random number of
the protocol from `protocol_rng`: a batch's plan from ("plan", batch index), a refit's
artificial samples from ("refit", fit number), a synthetic rater's comparison of trials i
and j from ("compare", i, j) and its score of trial i from ("score", i). A keyed generator
gives the same numbers in any process and in any order of the calls, so a study run through
the server's services draws what the headless study draws (`handover experiment
--through-server`). Pure numpy.
"""

from __future__ import annotations

import zlib

import numpy as np


def protocol_rng(seed: int, purpose: str, *index: int) -> np.random.Generator:
    """A generator keyed by (seed, purpose, index...): SeedSequence([seed, crc32(purpose),
    *index]). seed and every index must be >= 0."""
    if seed < 0 or any(i < 0 for i in index):
        raise ValueError(f"seed and indices must be >= 0, got {seed}, {index}")
    tag = zlib.crc32(purpose.encode("utf-8"))
    return np.random.default_rng(np.random.SeedSequence([seed, tag, *index]))
