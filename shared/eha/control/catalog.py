"""Named reference profiles, so that CLI, services and scenarios mean the same thing by a name."""

from __future__ import annotations

from pathlib import Path

from eha.control.profiles import TabulatedProfile, dig_and_dump, step_profile

#: name -> (factory, description)
PROFILES = {
    "dig-and-dump": (lambda: dig_and_dump(0.05), "four pulses +-0.05 m/s, section 5.3 (Figs 5.4/5.5)"),
    "dig-and-dump-0.07": (lambda: dig_and_dump(0.07), "four pulses +-0.07 m/s (Fig 5.6)"),
    "step-0.05": (lambda: step_profile(0.05, t_step=1.0, length_s=4.0), "one 4 s step of 0.05 m/s"),
    "step-input-1v": (lambda: step_profile(1.0, t_step=1.0, length_s=3.0), "1 V for 3 s (open-loop input mode)"),
}


def resolve_profile(spec: str):
    """A profile by name (``NAME*N`` repeats it N times), or a user CSV ``time,velocity`` by path."""
    name, star, count = spec.rpartition("*")
    if star and name in PROFILES:
        try:
            n = int(count)
        except ValueError:
            raise ValueError(f"{spec!r}: the repeat count after '*' must be an integer") from None
        if not 1 <= n <= 1000:
            raise ValueError(f"{spec!r}: repeat count must be 1..1000")
        return PROFILES[name][0]().repeated(n)
    if spec in PROFILES:
        return PROFILES[spec][0]()
    path = Path(spec)
    if path.suffix.lower() == ".csv":
        if not path.is_file():
            raise ValueError(f"profile file {spec!r} does not exist")
        return TabulatedProfile.from_csv(path)
    raise ValueError(f"unknown profile {spec!r}; names: {', '.join(PROFILES)}, or a .csv path")
