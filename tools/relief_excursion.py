"""Why a healthy run could reach the relief pressure: the de-energised valve start (docs/control.md, section 7).

The directional valve V1 used to start with both solenoids off and left that
state only when the measured load pressure passed +-Omega (0.2 MPa).  At light
load ``p_L`` stays near the small gravity force, inside the band, so a
retraction could begin with both paths closed: the single-rod cylinder's area
difference ``(A_a - A_b) v`` was then trapped in the rod side, both chambers
were compressed together (``p_L`` still inside the band) until the rod side
reached the relief valve.  Whether it happened depended on the sensor noise
(did a noise peak cross +-Omega before the first retraction?), hence runs that
differ only in seed, start time or controller differed.

This script prints, in-process (no Zenoh):

1. the fast loop (:func:`eha.sim.run_closed_loop`, current valve logic) for
   PID, FOPID and FTC (DoF_set 0) on the four pulses at 0/163/367 kg over seeds;
2. the services' per-sample path (:class:`eha.control.loop.VelocityLoop` +
   :class:`eha.plant.EHAPlant` + :class:`eha.plant.SensorModel`, as the
   controller and simulator services run it) at 0 kg with the valve logic as it
   was (``legacy``: both off until ``|p_L| > Omega``) and as it is, on the
   four pulses and on the tuner's short-rest move (docs/tuning.md section 6);
3. a trace around the excursion of one legacy run.

    python tools/relief_excursion.py              # about 30 s
    python tools/relief_excursion.py --seeds 5    # quicker
"""

from __future__ import annotations

import argparse

import numpy as np

from eha.control.fopid import FOPID
from eha.control.gains import preset
from eha.control.loop import LoopSettings, VelocityLoop
from eha.control.profiles import PulseTrain, dig_and_dump
from eha.plant import EHAPlant, PlantParams, SensorConfig, SensorModel
from eha.sim import FaultTolerantPair, run_closed_loop

RATE = 1000.0
DT = 1.0 / RATE
RELIEF = PlantParams().p_relief


def legacy_valve(p_l: float, y: bool, z: bool, omega: float) -> tuple[bool, bool]:
    """The solenoid logic before the fix: both off until ``|p_L|`` first exceeds ``omega``."""
    if p_l > omega:
        return True, False
    if p_l < -omega:
        return False, True
    return y, z


def fast_table(seeds: range) -> None:
    print(f"### Fast loop, current valve logic, four pulses 0.05 m/s, seeds {seeds.start}..{seeds.stop - 1}\n")
    print("| load | controller | runs at relief (> 6 MPa) | max p_a MPa (median / max) | "
          "max p_b MPa (median / max) | max abs u V |")
    print("|---|---|---|---|---|---|")
    make = {"pid": lambda: None, "fopid": lambda: FOPID(preset("healthy"), RATE),
            "ftc": lambda: FaultTolerantPair(FOPID(preset("healthy"), RATE), FOPID(preset("faulty"), RATE))}
    for load in (0.0, 163.0, 367.0):
        for kind, ctrl in make.items():
            rows = []
            for seed in seeds:
                r = run_closed_loop(dig_and_dump(), PlantParams(m_load=load), controller=ctrl(), seed=seed,
                                    dof_set=0.0)
                rows.append((r.p_a.max(), r.p_b.max(), np.abs(r.u).max()))
            a = np.array(rows) / np.array([1e6, 1e6, 1.0])
            print(f"| {load:g} kg | {kind} | {int(np.sum(a[:, :2].max(axis=1) > 6.0))}/{len(seeds)} | "
                  f"{np.median(a[:, 0]):.2f} / {a[:, 0].max():.2f} | {np.median(a[:, 1]):.2f} / {a[:, 1].max():.2f} | "
                  f"{a[:, 2].max():.2f} |")
    print()


def service_path(profile, load: float, kind: str, seed: int, legacy: bool) -> dict[str, np.ndarray]:
    """Per-sample run of the services' loop on the plant; the valve command is legacy or current."""
    settings = LoopSettings(controller=kind)
    loop = VelocityLoop(settings, RATE)
    loop.set_mode("reference")
    plant = EHAPlant(PlantParams(m_load=load))
    sensors = SensorModel(SensorConfig(), seed=seed)
    t, ref = profile.sample(RATE)
    n = t.size
    tr = {k: np.empty(n) for k in ("ref", "u", "y", "z", "p_a", "p_b", "p_l_meas", "x")}
    y = z = False
    for k in range(n):
        tr["p_a"][k], tr["p_b"][k], tr["x"][k] = plant.p_a, plant.p_b, plant.position
        pa, pb, x = sensors.to_physical(*sensors.sample(t[k], plant.p_a, plant.p_b, plant.position))
        out = loop.step(t[k], DT, x, pa, pb, command=ref[k])
        p_l = pa - settings.alpha_ab * pb
        y, z = legacy_valve(p_l, y, z, settings.hysteresis_pa) if legacy else (out.sol_y, out.sol_z)
        plant.step(t[k], DT, out.u, y, z)
        tr["ref"][k], tr["u"][k], tr["y"][k], tr["z"][k], tr["p_l_meas"][k] = ref[k], out.u, y, z, p_l
    tr["t"] = t
    return tr


def short_rest_profile(rest_s: float = 0.5) -> PulseTrain:
    """Up 0.05 m/s for 2 s and back, rests of ``rest_s`` (the tuner's case, docs/tuning.md section 6)."""
    return PulseTrain(pulses=((rest_s, 2.0, 0.05), (2.0 * rest_s + 2.0, 2.0, -0.05)), duration=3.0 * rest_s + 4.0)


def service_table(seeds: range) -> dict | None:
    print(f"### Services' loop path in-process, 0 kg, seeds {seeds.start}..{seeds.stop - 1}: "
          "valve logic before (legacy) and after the fix\n")
    print("| profile | controller | valve logic | runs at relief | max p_b MPa (median / max) | "
          "first solenoid at s (median / latest) | relief reached on a retraction (ref < 0) |")
    print("|---|---|---|---|---|---|---|")
    example = None
    for pname, prof in (("dig-and-dump", dig_and_dump()), ("short rests 0.5 s", short_rest_profile())):
        for kind in ("pid", "ftc"):
            for legacy in (True, False):
                pb, first, in_retraction = [], [], 0
                for seed in seeds:
                    tr = service_path(prof, 0.0, kind, seed, legacy)
                    on = np.flatnonzero((tr["y"] > 0) | (tr["z"] > 0))
                    first.append(tr["t"][on[0]] if on.size else np.inf)
                    pb.append(tr["p_b"].max() / 1e6)
                    if pb[-1] > 6.0:
                        onset = int(np.argmax(tr["p_b"] > 6e6))
                        in_retraction += tr["ref"][onset] < 0.0
                        if example is None and legacy:
                            example = dict(tr, seed=seed, kind=kind, profile=pname)
                pb, first = np.array(pb), np.array(first)
                n_relief = int(np.sum(pb > 6.0))
                print(f"| {pname} | {kind} | {'legacy' if legacy else 'current'} | {n_relief}/{len(seeds)} | "
                      f"{np.median(pb):.2f} / {pb.max():.2f} | {np.median(first):.2f} / {first.max():.2f} | "
                      f"{in_retraction}/{n_relief} |")
    print("\n(first solenoid `inf`: never energised in the run.)\n")
    return example


def trace(ex: dict) -> None:
    t = ex["t"]
    k = int(np.argmax(ex["p_b"] > 6e6))
    print(f"### Legacy run at relief: {ex['profile']}, {ex['kind']}, 0 kg, seed {ex['seed']}; "
          f"p_b passes 6 MPa at t = {t[k]:.2f} s\n")
    print("| t s | ref m/s | u V | sol y/z | p_a MPa | p_b MPa | p_L measured MPa | x m |")
    print("|---|---|---|---|---|---|---|---|")
    for j in range(max(0, k - 1400), min(t.size, k + 600), 100):
        print(f"| {t[j]:.2f} | {ex['ref'][j]:+.3f} | {ex['u'][j]:+.2f} | {int(ex['y'][j])}/{int(ex['z'][j])} | "
              f"{ex['p_a'][j] / 1e6:.2f} | {ex['p_b'][j] / 1e6:.2f} | {ex['p_l_meas'][j] / 1e6:+.3f} | "
              f"{ex['x'][j]:.4f} |")
    print()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 per cell")
    args = ap.parse_args(argv)
    fast_table(range(2 * args.seeds))
    ex = service_table(range(args.seeds))
    if ex is not None:
        trace(ex)
    print(f"Relief cracking pressure of the model: {RELIEF / 1e6:.2f} MPa.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
