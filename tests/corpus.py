"""The example-robot-data corpus: every URDF the wheel ships, loaded fixed- and floating-base,
compared with Pinocchio (float64) and measured in float32 against float64.

Used by ``test_corpus.py``; run as a script it prints the tables of docs/testing.md and
rewrites them there (between the ``corpus`` and ``corpus-float32`` markers)::

    .venv/bin/python tests/corpus.py             # tables on stdout and in docs/testing.md
    .venv/bin/python tests/corpus.py --no-write  # on stdout only (either: a few minutes)

A file either loads with the default options, or fails with the error listed in
``EXPECTED_ERRORS`` and (where an opt-in exists) loads with the options listed there.
"""

from __future__ import annotations

import dataclasses
import glob
import os
import re
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from reference import (  # noqa: E402
    erd_path,
    pinocchio_reference,
    with_random_armature,
)

import jaxdyn  # noqa: E402
from jaxdyn.io.urdf import load_urdf  # noqa: E402

QUANTITIES = ("inverse_dynamics", "mass_matrix", "forward_dynamics")
NSTATES = 8

_MIMIC_ERROR = "pass couple_mimic=True to couple them"
_MIMIC = [({}, _MIMIC_ERROR), ({"ignore_mimic": True}, None)]
_NOT_PSD = [({}, "inertia is not positive semi-definite"), ({"invalid_inertia": "warn"}, None)]
_NO_JOINT = [({}, "the model has no moving joint")]

#: file (under robots/) -> {floating_base: steps}; each step is (loading options, the
#: ModelError they get, or None: it loads). A file not listed loads with the default options,
#: both ways.
EXPECTED_ERRORS: dict[str, dict[bool, list[tuple[dict, str | None]]]] = {
    **{f: {False: _MIMIC, True: _MIMIC} for f in (
        "alex_description/urdf/alex_psyonic_hands.urdf",
        "baxter_description/urdf/baxter.urdf",
        "panda_description/urdf/panda.urdf",
        "panda_description/urdf/panda_collision.urdf",
        "pr2_description/urdf/pr2.urdf",
        "talos_data/robots/talos_full_v2.urdf",
        "talos_data/robots/talos_full_v2_box.urdf",
        "tiago_pro_description/robots/tiago_pro.urdf",
    )},
    # With its mimic joints made independent, the hand joint 'LHand' moves only massless
    # finger links: the mass matrix would be singular.
    "romeo_description/urdf/romeo.urdf": {fl: [
        ({}, _MIMIC_ERROR), ({"ignore_mimic": True}, "moves only massless links")]
        for fl in (False, True)},
    # A moving link's inertia has a negative eigenvalue (-0.021 kg m^2): wrong in the file;
    # kept, the gripper joints still move only massless links.
    "romeo_description/urdf/romeo_laas_small.urdf": {fl: [
        ({}, "inertia is not positive semi-definite"),
        ({"invalid_inertia": "warn"}, "moves only massless links")] for fl in (False, True)},
    # The antennas' inertias (1 mg links) have eigenvalues down to -3.5e-8 kg m^2.
    **{f: {False: _NOT_PSD, True: _NOT_PSD} for f in (
        "tiago_description/robots/tiago.urdf",
        "tiago_description/robots/tiago_dual.urdf",
        "tiago_description/robots/tiago_no_hand.urdf",
    )},
    # <robot> without a name: invalid URDF (Pinocchio's urdfdom refuses it too).
    "ur_description/urdf/ur3.urdf": {fl: [({}, "<robot> misses its 'name'")]
                                     for fl in (False, True)},
    # A single link: fixed to the world nothing moves; floating it is one free body.
    "hector_description/robots/quadrotor_base.urdf": {False: _NO_JOINT},
    "iris_description/robots/iris_simple.urdf": {False: _NO_JOINT},
}


def corpus_root() -> str:
    return erd_path("")


def corpus_files() -> list[str]:
    """Every ``.urdf`` under example-robot-data's robots/ folder, relative to it, sorted."""
    root = corpus_root()
    files = glob.glob(os.path.join(root, "**", "*.urdf"), recursive=True)
    return sorted(os.path.relpath(f, root) for f in files)


def load(rel: str, floating: bool, dtype=np.float64, **options):
    """jaxdyn's model of one corpus file (warnings about kept invalid inertias silenced)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_urdf(erd_path(rel), floating_base=floating, dtype=dtype, **options)


def loading_steps(rel: str, floating: bool) -> list[tuple[dict, str | None]]:
    """(options, expected ModelError or None) in order; by default: loads as it is."""
    return EXPECTED_ERRORS.get(rel, {}).get(floating, [({}, None)])


def loading_options(rel: str, floating: bool) -> dict | None:
    """Options that load the file: {} (defaults), an opt-in, or None (it cannot load)."""
    return next((opts for opts, error in loading_steps(rel, floating) if error is None), None)


def pinocchio_model(rel: str, floating: bool):
    import pinocchio as pin

    path = erd_path(rel)
    return (pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer()) if floating
            else pin.buildModelFromUrdf(path))


def _quantities(model, q, qd, qdd, tau):
    return {
        "inverse_dynamics": jaxdyn.inverse_dynamics(model, q, qd, qdd),
        "mass_matrix": jaxdyn.mass_matrix(model, q),
        "forward_dynamics": jaxdyn.forward_dynamics(model, q, qd, tau),
    }


#: One compile per (tree, dtype) (``structure_only``); the states are looped over in Python
#: (tracing a vmapped version costs more than it saves for a few states).
quantities = jax.jit(_quantities)


def random_states(model, seed: int, n: int = NSTATES, velocity_scale: float = 3.0):
    """n random (q, qd, qdd, tau), float64 NumPy (no compile), drawn as
    ``jaxdyn.random_configuration`` does: 1-dof joints uniform within their limits intersected
    with [-pi, pi] (revolute) or [-1, 1] (prismatic), quaternions uniform, base positions in
    [-1, 1]."""
    rng = np.random.default_rng(seed)
    lower, upper = np.asarray(model.q_lower, float), np.asarray(model.q_upper, float)
    q = np.zeros((n, model.nq))
    for i, jt in enumerate(model.joint_types):
        sq = model.q_slice(i)
        if jt in ("revolute", "continuous", "prismatic"):
            r = 1.0 if jt == "prismatic" else np.pi
            lo, hi = max(lower[i], -r), min(upper[i], r)
            if lo > hi:
                lo, hi = lower[i], upper[i]
            q[:, sq] = rng.uniform(lo, hi, (n, 1))
        else:
            quat = rng.standard_normal((n, 4))
            quat /= np.linalg.norm(quat, axis=1, keepdims=True)
            q[:, sq] = quat if jt == "ball" else np.hstack([rng.uniform(-1, 1, (n, 3)), quat])
    qd = velocity_scale * rng.standard_normal((n, model.nv))
    qdd, tau = (10.0 * rng.standard_normal((n, model.nv)) for _ in range(2))
    return q, qd, qdd, tau


def structure_only(model: jaxdyn.Model) -> jaxdyn.Model:
    """``model`` with its names replaced by indices and one frame per body: what the compiled
    ID, M and FD depend on is then its topology (parents, joint types) and dtype alone, so the
    67 distinct trees of the 130 configurations compile once each. The numbers are the same:
    names and frames do not enter these kernels (a Model's static fields are its jit key)."""
    n = model.nbodies
    return dataclasses.replace(
        model, body_names=tuple(f"body{i}" for i in range(n)),
        joint_names_by_body=tuple(f"joint{i}" for i in range(n)),
        frame_names=tuple(f"frame{i}" for i in range(n)), frame_bodies=tuple(range(n)),
        frame_rotation=jnp.broadcast_to(jnp.eye(3, dtype=model.dtype), (n, 3, 3)),
        frame_translation=jnp.zeros((n, 3), model.dtype))


def _evaluate_states(model, states) -> list[dict]:
    model = structure_only(model)
    return [jax.tree_util.tree_map(np.asarray, quantities(model, *(x[k] for x in states)))
            for k in range(len(states[0]))]


def relative_error(actual, expected) -> float:
    """max |actual - expected| / max |expected| (the reference's max-abs scale)."""
    expected = np.asarray(expected, np.float64)
    scale = float(np.max(np.abs(expected))) or 1.0
    return float(np.max(np.abs(np.asarray(actual, np.float64) - expected))) / scale


def evaluate(rel: str, floating: bool, options: dict, float32: bool = True) -> dict:
    """Load one corpus configuration and measure it.

    Every 1-dof joint gets a random armature (on both sides). Returns a row: file, floating,
    options, nq, nv, nbodies, ``pinocchio`` (max relative error per quantity over the states,
    float64) and, if ``float32``, ``float32`` (per quantity, the relative error of each state's
    float32 result against float64: a list; else empty lists).
    """
    model = load(rel, floating, np.float64, **options)
    seed = sum(map(ord, rel)) + int(floating)
    rng = np.random.default_rng(seed)
    model, pin_model = with_random_armature(model, pinocchio_model(rel, floating), rng, 0.0, 0.1)
    states = random_states(model, seed)
    ours = _evaluate_states(model, states)
    pin_err = dict.fromkeys(QUANTITIES, 0.0)
    for k, out in enumerate(ours):
        ref = pinocchio_reference(pin_model, model, *(x[k] for x in states))
        for what in QUANTITIES:
            pin_err[what] = max(pin_err[what], relative_error(out[what], ref[what]))

    f32_err = {what: [] for what in QUANTITIES}
    if float32:
        ours32 = _evaluate_states(model.astype(jnp.float32),
                                  [np.asarray(x, np.float32) for x in states])
        for out32, out in zip(ours32, ours):
            for what in QUANTITIES:
                f32_err[what].append(relative_error(out32[what], out[what]))
    return {"file": rel, "floating": floating, "options": options, "nq": model.nq,
            "nv": model.nv, "nbodies": model.nbodies, "pinocchio": pin_err, "float32": f32_err}


def robot_name(rel: str) -> str:
    return os.path.splitext(os.path.basename(rel))[0]


#: ``main`` writes its tables into this page, each between its pair of markers.
DOCS_PAGE = os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "docs",
                         "testing.md")
DOCS_MARKERS = ("<!-- corpus:start -->", "<!-- corpus:end -->")
FLOAT32_MARKERS = ("<!-- corpus-float32:start -->", "<!-- corpus-float32:end -->")


def _tables(rows: list[dict], failures: list[tuple[str, bool, dict, str]]
            ) -> tuple[str, str, str]:
    """(the configurations that load, the errors of the others, the float32 envelope)."""
    loaded = ["| robot (file) | base | options | nq | nv | bodies | max rel. error vs "
              "Pinocchio (ID / M / FD) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        e = r["pinocchio"]
        opts = ", ".join(f"{k}={v!r}" for k, v in r["options"].items()) or "-"
        loaded.append(f"| {r['file']} | {'floating' if r['floating'] else 'fixed'} | {opts} | "
                      f"{r['nq']} | {r['nv']} | {r['nbodies']} | "
                      + " / ".join(f"{e[w]:.1e}" for w in QUANTITIES) + " |")
    failed = ["| file | base | options | error (ModelError) |", "|---|---|---|---|"]
    for rel, floating, opts, msg in failures:
        opts = ", ".join(f"{k}={v!r}" for k, v in opts.items()) or "-"
        failed.append(f"| {rel} | {'floating' if floating else 'fixed'} | {opts} | {msg} |")
    envelope = ["| quantity | states | median | 99th percentile | max |", "|---|---|---|---|---|"]
    for what, (n, med, p99, mx) in float32_envelope(rows).items():
        envelope.append(f"| {what} | {n} | {med:.1e} | {p99:.1e} | {mx:.1e} |")
    return "\n".join(loaded), "\n".join(failed), "\n".join(envelope)


def markdown_tables(rows: list[dict], failures: list[tuple[str, bool, dict, str]]) -> str:
    """The corpus tables (the configurations that load, the errors of the others, the float32
    envelope), one after the other."""
    return "\n\n".join(_tables(rows, failures))


def docs_blocks(rows: list[dict], failures: list[tuple[str, bool, dict, str]]) -> dict:
    """{markers: text} of docs/testing.md: the first two tables folded in a <details>, and the
    float32 envelope."""
    loaded, failed, envelope = _tables(rows, failures)
    details = (f"<details><summary>The {len(rows)} configurations that load, and the errors of "
               f"the others</summary>\n\n{loaded}\n\n{failed}\n\n</details>")
    return {DOCS_MARKERS: details, FLOAT32_MARKERS: envelope}


def write_docs(blocks: dict, path: str = DOCS_PAGE) -> None:
    """Replace the text between each pair of markers of ``path`` by its block."""
    text = open(path, encoding="utf-8").read()
    for (start, end), block in blocks.items():
        if text.count(start) != 1 or text.count(end) != 1:
            raise SystemExit(f"{path} needs one {start} ... {end} block")
        head, rest = text.split(start, 1)
        _, tail = rest.split(end, 1)
        text = head + start + "\n" + block + "\n" + end + tail
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)


def float32_envelope(rows: list[dict]) -> dict[str, tuple[int, float, float, float]]:
    """Per quantity over all rows and states: (count, median, 99th percentile, max)."""
    out = {}
    for what in QUANTITIES:
        errs = np.concatenate([np.asarray(r["float32"][what], float) for r in rows])
        out[what] = (len(errs), float(np.median(errs)), float(np.percentile(errs, 99)),
                     float(errs.max()))
    return out


def first_line_of_error(rel: str, floating: bool, options: dict) -> str:
    try:
        load(rel, floating, **options)
    except Exception as e:  # noqa: BLE001 - reported as text
        msg = str(e).split(" in /")[0]
        msg = re.sub(r" \(eigenvalues [^)]*\)| \(link [^)]*\)|: the mass matrix.*", "", msg)
        return re.sub(r"\s+", " ", msg)
    return "(loads)"


def main(write: bool = True):
    rows, failures = [], []
    for rel in corpus_files():
        for floating in (False, True):
            for opts, error in loading_steps(rel, floating):
                if error is not None:
                    failures.append((rel, floating, opts, first_line_of_error(rel, floating, opts)))
            options = loading_options(rel, floating)
            if options is None:
                continue
            rows.append(evaluate(rel, floating, options, float32=floating))
            print(f"{rel} {floating}: {rows[-1]['pinocchio']}", file=sys.stderr, flush=True)
    print(markdown_tables(rows, failures))
    if write:
        write_docs(docs_blocks(rows, failures))
        print(f"written into {os.path.normpath(DOCS_PAGE)}", file=sys.stderr)


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main(write="--no-write" not in sys.argv[1:])
