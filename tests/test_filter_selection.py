"""The number and place of the peak filters (casapeak.design.filter_selection).

References: a synthetic record with lines of known frequency and amplitude over white noise
(their bins and sub-bin frequencies are known), and a stand-in design whose predicted window
ratio is given per filter set, so that the forward selection's choices are known in advance.
"""

from __future__ import annotations

import numpy as np
import pytest

from casapeak.design.filter_selection import candidate_lines, select_filters
from casapeak.exceptions import InfeasibleError
from casapeak.spectrum import error_spectrum


@pytest.fixture(scope="module")
def spectrum():
    fs, T = 10_000.0, 1.5
    t = np.arange(int(fs * T)) / fs
    rng = np.random.default_rng(3)
    x = (5e-6 * np.sin(2 * np.pi * 6.667 * t) + 2e-6 * np.sin(2 * np.pi * 13.333 * t + 0.4)
         + 4e-7 * np.sin(2 * np.pi * 41.3 * t) + 1e-9 * rng.standard_normal(t.size))
    return error_spectrum(t, x[None, :], t_window_s=(t[0], t[-1]), axes=("x",))


def test_candidate_lines_are_the_lines_above_the_floor_largest_first(spectrum):
    lines = candidate_lines(spectrum, "x", (1.0, 100.0))
    freqs = [x["freq_hz"] for x in lines]
    assert len(lines) == 3
    assert freqs[0] == pytest.approx(6.667, abs=0.05) and freqs[1] == pytest.approx(13.333, abs=0.05)
    assert freqs[2] == pytest.approx(41.3, abs=0.05)
    assert [x["amplitude"] for x in lines] == sorted((x["amplitude"] for x in lines), reverse=True)
    assert all(x["above_floor_db"] > 20 for x in lines)
    # a band that leaves the largest line out does not return it
    assert all(x["freq_hz"] > 10 for x in candidate_lines(spectrum, "x", (10.0, 100.0)))


def test_harmonics_of_the_expected_frequency_are_marked(spectrum):
    lines = candidate_lines(spectrum, "x", (1.0, 100.0), expected_hz=6.667)
    assert lines[0]["source"] in ("peak", "harmonic 1") and len(lines) == 3
    # only lines above the floor count: the 3rd harmonic (20 Hz) has none here
    assert not any(abs(x["freq_hz"] - 20.0) < 0.5 for x in lines)


def _stand_in(ratios: dict):
    class Result:
        def __init__(self, alpha):
            self.chosen = {"alpha": alpha, "params": []}

    def design_set(freqs):
        key = tuple(round(f, 3) for f in freqs)
        if key not in ratios:
            raise InfeasibleError(f"no filter set {key}")
        r = ratios[key]
        return Result(1e6 * len(freqs)), {"ratio": r, "offered": r < 0.99, "reason": "no gain"}

    return design_set


def test_forward_selection_keeps_a_line_only_when_it_lowers_the_window_enough():
    ratios = {(6.667,): 0.27, (6.667, 13.333): 0.11, (6.667, 13.333, 20.0): 0.105, (6.667, 13.333, 41.3): 0.6}
    chosen, best, rows = select_filters([6.667, 13.333, 20.0, 41.3], _stand_in(ratios), threshold=0.02)
    assert chosen == [6.667, 13.333] and best.chosen["alpha"] == 2e6
    assert [r["kept"] for r in rows] == [True, True, False, False]
    assert [r["chosen"] for r in rows] == [False, True, False, False]
    assert "not more than 2" in rows[2]["why"]


def test_forward_selection_records_a_set_that_has_no_design_and_goes_on():
    ratios = {(6.667,): 0.5, (6.667, 41.3): 0.3}
    chosen, _, rows = select_filters([6.667, 13.333, 41.3], _stand_in(ratios), threshold=0.02)
    assert chosen == [6.667, 41.3]
    assert rows[1]["predicted_ratio"] is None and rows[1]["why"].startswith("InfeasibleError")


def test_forward_selection_offers_nothing_when_no_line_helps():
    chosen, best, rows = select_filters([5.0], _stand_in({(5.0,): 1.002}), threshold=0.02)
    assert chosen == [] and best is None and rows[0]["offered"] is False and rows[0]["chosen"] is False


def test_at_most_max_filters():
    ratios = {(1.0,): 0.5, (1.0, 2.0): 0.3, (1.0, 2.0, 3.0): 0.1}
    chosen, _, rows = select_filters([1.0, 2.0, 3.0], _stand_in(ratios), max_filters=2)
    assert chosen == [1.0, 2.0] and len(rows) == 2
