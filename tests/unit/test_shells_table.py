"""The shells table says how the batch and the processes compare, the estimate too."""

from __future__ import annotations

from swarm.bench.search import shells_table


def _row(method, success, error, estimate, overruns=0):
    return {"method": method, "success": success, "settled": success, "final_error_m": error,
            "estimate_error_m": estimate, "overruns": overruns}


def test_the_table_has_each_shells_estimate_error_median():
    batch = [_row("m", True, 1.0, 0.1), _row("m", True, 1.2, 0.3), _row("m", False, 9.0, 0.2)]
    procs = [_row("m", True, 1.1, 0.4, 2), _row("m", True, 1.0, None, 1),
             _row("m", True, 1.3, 0.6)]
    table = shells_table(batch, procs).splitlines()
    assert "estimate error median batch / processes (m)" in table[0]
    cells = [c.strip() for c in table[2].strip("|").split("|")]
    assert cells[0] == "m" and cells[1] == "3"
    assert cells[7] == "0.20 / 0.50"  # the run without an estimate is left out
    assert cells[8] == "3"
    assert cells[5] == "2/3 / 3/3"
