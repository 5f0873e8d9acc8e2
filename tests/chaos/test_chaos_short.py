"""Short form of the chaos soak (tools/chaos_soak.py): one of each fault that needs no root, in order.

The long form (30 min, random faults, all services) is a tools/ run; this one
keeps the default suite honest about the same properties: no unsafe interval,
the actuator safe within the guard's budget after the command path is cut, no
service wedged, threads bounded.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

TOOL = Path(__file__).resolve().parents[2] / "tools" / "chaos_soak.py"


def load_tool():
    spec = importlib.util.spec_from_file_location("chaos_soak", TOOL)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_short_chaos_run_stays_safe_and_answering(tmp_path):
    soak = load_tool()
    figures = soak.main(["--duration", "24", "--interval", "3", "--services", "simulator,controller",
                         "--faults", "seq-jump,malformed,big-payload,sigkill,sigstop", "--sequence",
                         "--seed", "3", "--json", str(tmp_path / "figures.json")])
    assert figures["faults_injected"] >= 3  # a killed service's restart takes most of a loaded machine's time
    assert figures["unsafe_intervals"] == 0, figures["unsafe_examples"]
    assert figures["wedged_services"] == 0
    assert figures["never_safe_after_fault"] == 0
    # The guard's 50 ms budget plus the hub's view of it on a loaded machine.
    assert figures["max_time_to_safe_s"] is None or figures["max_time_to_safe_s"] < 1.0
    for name, res in figures["resources"].items():
        # Our own threads (named "python") must not grow with messages or faults: a thread per
        # message would add hundreds in the 600-payload malformed burst. Zenoh's runtime threads
        # (rx-/tx- per link, a lazily started watchdog) come and go with the peers: a killed and
        # restarted peer leaves its link threads for a while (17 -> 22 seen beside two burners).
        python_first = res["threads_by_name_first"].get("python", 0)
        assert res["threads_by_name_max"].get("python", 0) <= python_first + 2, (name, res)
        assert res["threads_max"] <= res["threads_first"] + 8, (name, res)
