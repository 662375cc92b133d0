"""Same maths: today's training step equals the paper-form step it replaced ([fast-train]).

The golden record (``golden/step_golden_v1.npz``, see :mod:`tests.models_src.train.step_record`)
holds every loss term and a fingerprint of every gradient of one stage-1 and one stage-2 step
of the commit before the speed-ups, in float64. Today's step on the same batch and seed must
give the same terms and gradients; in float64 rounding is ~1e-11, so a change of what is
computed (a dropped term, a detached path, a different mask) cannot hide under the tolerance.

The golden step gave a crop the bins of the crop's own width; today's gives it those of the
uncropped frame, so today's step runs with the reference width that makes the two bins equal
(``SAME_BINS_REF_WIDTH``), and a test checks that the plain tiny model's bins differ.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.models_src.train.step_record import (SAME_BINS_REF_WIDTH, build_objective,
                                                fixed_batch, load_record, record_both_stages,
                                                step_record)

GOLDEN = Path(__file__).parent / "golden" / "step_golden_v1.npz"
#: Relative tolerance of terms and gradients; gradients at most 1e-5 of the stage's largest
#: gradient norm are compared against that floor (they are rounding noise, e.g. conv biases
#: in front of an instance norm, whose true gradient is 0).
RTOL = 1e-7
FLOOR = 1e-5


@pytest.fixture(scope="module")
def records():
    return load_record(GOLDEN), record_both_stages("float64", SAME_BINS_REF_WIDTH)


def _scale(golden: dict[str, float], key: str) -> float:
    stage = key.split("/")[0]
    if "/grad_" not in key:
        return abs(golden[key])
    largest = max(v for k, v in golden.items() if k.startswith(f"{stage}/grad_norm/"))
    own = abs(golden[key.replace("grad_proj", "grad_norm")])
    return max(own, FLOOR * largest)


def test_same_terms_and_parameters_with_gradients(records):
    golden, today = records
    assert set(today) == set(golden)


@pytest.mark.parametrize("stage", ["stage1", "stage2"])
def test_every_term_and_gradient_equals_the_paper_form_step(records, stage):
    golden, today = records
    keys = [k for k in golden if k.startswith(f"{stage}/")]
    errors = {k: abs(today[k] - golden[k]) / max(_scale(golden, k), 1e-30) for k in keys}
    worst = max(errors, key=errors.get)
    assert errors[worst] <= RTOL, f"{worst}: {today[worst]!r} vs golden {golden[worst]!r}"


def test_the_golden_steps_bins_differ_from_the_frame_width_bins(records):
    # The tiny model's own reference width (1280) gives the crops the 80-px frame's bins,
    # 80/64 of the golden step's: its stage-1 photometric term is not the golden one.
    golden, _ = records
    batch = {k: v.double() if v.is_floating_point() else v for k, v in fixed_batch().items()}
    own = step_record(build_objective().double(), batch, 1)["total"]
    assert SAME_BINS_REF_WIDTH == 1600
    assert abs(own - golden["stage1/total"]) > 1e-6 * abs(golden["stage1/total"])
