"""Every URDF shipped by example-robot-data, fixed and floating base (``corpus.py``).

* ``test_loads_or_fails_clearly``: each (file, base) loads with the default options, or
  raises exactly the ``ModelError``s listed in ``corpus.EXPECTED_ERRORS`` (and then loads
  with the opt-in listed there, if any).
* ``test_agrees_with_pinocchio``: every configuration that loads matches Pinocchio's rnea, crba
  and aba in float64 at random states (random armature on both sides), relative error
  <= 1e-9; floating-base configurations also measure float32 against float64 and must stay
  inside ``FLOAT32_ENVELOPE``. Each row goes to the summary table printed at the end of the
  run (``conftest.pytest_terminal_summary``).
"""

from __future__ import annotations

import re
import warnings

import corpus
import numpy as np
import pytest

import jaxdyn

pin = pytest.importorskip("pinocchio")

RTOL = 1e-9
#: float32 vs float64, largest relative error allowed per quantity in any corpus state: about
#: 5x the largest seen (docs/testing.md, "float32 error envelope").
FLOAT32_ENVELOPE = {"inverse_dynamics": 5e-6, "mass_matrix": 5e-6, "forward_dynamics": 3e-5}

FILES = corpus.corpus_files()
CASES = [(rel, floating) for rel in FILES for floating in (False, True)]
IDS = [f"{corpus.robot_name(rel)}-{'floating' if fl else 'fixed'}" for rel, fl in CASES]
LOADABLE = [(c, i) for c, i in zip(CASES, IDS) if corpus.loading_options(*c) is not None]


def test_the_corpus_is_all_there():
    assert len(FILES) >= 60, f"only {len(FILES)} URDFs under {corpus.corpus_root()}"
    listed = set(corpus.EXPECTED_ERRORS)
    assert listed <= set(FILES), f"EXPECTED_ERRORS names missing files: {listed - set(FILES)}"


@pytest.mark.parametrize("rel, floating", CASES, ids=IDS)
def test_loads_or_fails_clearly(rel, floating):
    for options, error in corpus.loading_steps(rel, floating):
        if error is None:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                model = corpus.load_urdf(corpus.erd_path(rel), floating_base=floating,
                                         **options)
            assert model.nv >= 1
            if options.get("invalid_inertia") == "warn":  # each kept inertia is reported
                assert any("kept as given" in str(w.message) for w in caught)
            else:
                assert not caught, [str(w.message) for w in caught]
            continue
        with pytest.raises(jaxdyn.ModelError, match=re.escape(error)) as info:
            corpus.load(rel, floating, **options)
        assert rel in str(info.value), f"the error does not name the file: {info.value}"


@pytest.mark.parametrize("rel, floating", [c for c, _ in LOADABLE], ids=[i for _, i in LOADABLE])
def test_agrees_with_pinocchio(rel, floating, record_property):
    options = corpus.loading_options(rel, floating)
    row = corpus.evaluate(rel, floating, options, float32=floating)
    record_property("corpus_row", row)
    for what, err in row["pinocchio"].items():
        assert err <= RTOL, f"{rel} ({'floating' if floating else 'fixed'}) {what}: relative " \
                            f"error {err:.2e} vs Pinocchio > {RTOL:.0e}"
    for what, errs in row["float32"].items():
        if not errs:
            continue
        worst = float(np.max(errs))
        assert worst <= FLOAT32_ENVELOPE[what], (
            f"{rel} {what}: float32 relative error {worst:.2e} outside the envelope "
            f"{FLOAT32_ENVELOPE[what]:.0e}")
