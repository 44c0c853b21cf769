"""Named context distributions: how fast the simulated people approach (m/s).

The context s is the speed of the person's hand as the robot estimates it (the paper's
context). A preset names the static and dynamic bands a study draws from (each with
probability 1/2 by default) and the fixed contexts its policy is evaluated at.

| preset  | static band (m/s) | dynamic band (m/s) | evaluated at (m/s)                 |
|---------|-------------------|--------------------|------------------------------------|
| authors | 0.10 .. 0.35      | 0.35 .. 0.60       | 0.12, 0.20, 0.28 / 0.42, 0.50, 0.58 |
| runner  | 0.10 .. 0.35      | 0.60 .. 1.20       | 0.12, 0.20, 0.28 / 0.60, 0.90, 1.20 |

- `authors` (the default) is what the paper's robot saw: one of four levels drawn uniformly,
  1-2 static and 3-4 dynamic, with logged hand speeds of about 0.11-0.58 m/s (docs/sources.md,
  the authors' code and notes). Four even levels sit near 0.11, 0.27, 0.42 and 0.58 m/s, and
  the bands split at 0.35 m/s, the midpoint of levels 2 and 3 (the simulator's switch from
  a person who stops to one who walks through, sim/taker.py).
- `runner` is ours: a runner passing a water station, faster than anything the authors ran
  (the dynamic band this project used before it followed the authors' speeds).
"""

from __future__ import annotations

from dataclasses import dataclass

# sim.taker.DYNAMIC_SPEED_M_PER_S: the learning layer does not import the simulator, so a
# test keeps the two equal.
STATIC_DYNAMIC_SPLIT_M_PER_S = 0.35


@dataclass(frozen=True)
class ContextPreset:
    """A named context distribution and its evaluation contexts (all m/s)."""

    name: str
    static_m_per_s: tuple[float, float]
    dynamic_m_per_s: tuple[float, float]
    eval_static_m_per_s: tuple[float, ...]
    eval_dynamic_m_per_s: tuple[float, ...]
    report_static_m_per_s: float
    report_dynamic_m_per_s: float
    meaning: str


AUTHORS = ContextPreset(
    name="authors",
    static_m_per_s=(0.10, 0.35),
    dynamic_m_per_s=(0.35, 0.60),
    eval_static_m_per_s=(0.12, 0.20, 0.28),
    eval_dynamic_m_per_s=(0.42, 0.50, 0.58),
    report_static_m_per_s=0.20,
    report_dynamic_m_per_s=0.50,
    meaning="the paper's speeds: hand speeds of about 0.1-0.6 m/s, four levels, 1-2 static",
)
RUNNER = ContextPreset(
    name="runner",
    static_m_per_s=(0.10, 0.35),
    dynamic_m_per_s=(0.60, 1.20),
    eval_static_m_per_s=(0.12, 0.20, 0.28),
    eval_dynamic_m_per_s=(0.60, 0.90, 1.20),
    report_static_m_per_s=0.20,
    report_dynamic_m_per_s=1.20,
    meaning="ours: a runner passing a water station, dynamic at 0.6-1.2 m/s",
)
PRESETS: dict[str, ContextPreset] = {p.name: p for p in (AUTHORS, RUNNER)}
DEFAULT_PRESET = AUTHORS.name


def preset(name: str) -> ContextPreset:
    """The preset called `name`, or ValueError naming the known ones."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown context preset {name!r}; known: {sorted(PRESETS)}") from None
