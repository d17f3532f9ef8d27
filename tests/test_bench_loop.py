"""`cellctl bench loop` runs end to end: the service's loop and the C loop built with cc,
reported with the keys of docs/design.md 3.6 (figures are not checked: speed is the
bench's business, not the tests')."""

import json
import os
import shutil
import subprocess
import sys

import pytest
from hostload import StolenCpu, known_if_stolen


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler (cc)")
def test_bench_loop_prints_both_loops_with_the_same_keys():
    r = subprocess.run([sys.executable, "-m", "cellctl.cli", "bench", "loop", "--duration", "2",
                        "--json"], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "CELLCTL__SIM__SERVICE_VISION": "truth"})
    assert r.returncode == 0, r.stderr[-1500:]
    d = json.loads(r.stdout)
    keys = {"p50_us", "p99_us", "p999_us", "max_us", "late"}
    assert d["bench"] == "loop" and keys <= set(d["python"]) and keys <= set(d["c"])
    assert d["ticks"]["python"] > 500 and d["ticks"]["c"] == 2000
    assert d["compute_us"]["median"] is not None
    # every cable of a working cell is done: a stopped cell's ticks would be in the figures
    assert d["cables_not_done"] == [], d["cables_not_done"]


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler (cc)")
def test_the_c_loop_sits_half_a_period_off_a_given_grid_and_reports_when_stopped(tmp_path):
    """The C loop beside the Python one (`bench loop --hil`): its deadlines half a
    period off the grid it is given; stopped by SIGTERM, it reports the ticks it ran."""
    import signal
    import time

    from cellctl.bench.loop import build_c_loop

    exe = build_c_loop(tmp_path)
    grid_ns = time.monotonic_ns() - 123_457
    p = subprocess.Popen([str(exe), "1000000", "100000", "0", "0", "raw", str(grid_ns)],
                         stdout=subprocess.PIPE, text=True)
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=10)
    assert p.returncode == 0
    d = json.loads(out)
    assert (d["first_deadline_ns"] - grid_ns) % 1_000_000 == 500_000
    assert 100 < d["ticks"] < 100_000 and len(d["lateness_ns"]) == d["ticks"]
    assert all(v >= 0 for v in d["lateness_ns"])


def test_bench_loop_over_hil_reports_the_service_loop_and_late_drive_cycles(root):
    """`bench loop --hil`: the loop of the service with the device drivers against the
    HIL server, over one exp1 cable, and the C loop beside it on the same core, half a
    period off its deadline grid (pausing the Python loop would stop the drives). A known
    failure until session fourteen while the host stole CPU (the loop over HIL stopped
    early: 382 ticks where more than 1000 are asked); now only if the host stole
    STEAL_LIMIT or more meanwhile."""
    with StolenCpu() as stolen:
        r = subprocess.run([sys.executable, "-m", "cellctl.cli", "bench", "loop", "--hil",
                            "--json"], capture_output=True, text=True, timeout=180, cwd=root)
    known_if_stolen(stolen, _hil_bench_as_specified, r)


def _hil_bench_as_specified(r) -> None:
    assert r.returncode == 0, r.stderr[-1500:]
    d = json.loads(r.stdout)
    assert d["bench"] == "loop" and d["ticks"]["python"] > 1000
    assert {"p50_us", "p99_us", "late"} <= set(d["python"]) <= set(d["c"])
    assert d["ticks"]["c"] > 1000 and d["c_beside"]["grid_offset_us"] == pytest.approx(500)
    assert d["c_beside"]["cpu"] >= 0
    hil = d["hil"]
    assert hil["scenario"] == "exp1" and hil["commissioning_s"] > 0
    assert hil["service_start_s"] > hil["commissioning_s"]
    assert isinstance(hil["late_device_cycles"], int) and hil["cable"] is not None
