"""frame_velocity_derivatives and frame_acceleration_derivatives against Pinocchio's
getFrameVelocityDerivatives / getFrameAccelerationDerivatives (after
computeForwardKinematicsDerivatives), float64, a floating and a fixed base."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdyn

pin = pytest.importorskip("pinocchio")

from models import get, pinocchio_model  # noqa: E402
from reference import PinocchioMap  # noqa: E402

CASES = [("solo12", "FL_FOOT"), ("panda_urdf", "panda_hand")]
FRAMES = {"local": "LOCAL", "world": "WORLD", "local_world_aligned": "LOCAL_WORLD_ALIGNED"}


def _ours(D, P):
    """Pinocchio's (6, nv) derivative in jaxdyn's rows ([angular; linear]) and columns."""
    return np.concatenate([D[3:], D[:3]]) @ P


@pytest.mark.parametrize("robot,target", CASES)
def test_frame_derivatives_match_pinocchio(robot, target):
    model = get(robot, np.float64)
    pm = pinocchio_model(robot)
    pmap = PinocchioMap(model, pm)
    data = pm.createData()
    fid = pm.getFrameId(target)
    for seed in range(2):
        q = jaxdyn.random_configuration(model, jax.random.PRNGKey(seed))
        qd, qdd = (jnp.asarray(x) for x in np.random.default_rng(seed).standard_normal(
            (2, model.nv)))
        pin.computeForwardKinematicsDerivatives(pm, data, pmap.q(q), pmap.P @ np.asarray(qd),
                                                pmap.P @ np.asarray(qdd))
        for ref, name in FRAMES.items():
            rf = getattr(pin.ReferenceFrame, name)
            dv_dq, dv_dqd = jaxdyn.frame_velocity_derivatives(model, q, qd, target,
                                                              reference=ref)
            pv_dq, pv_dv = pin.getFrameVelocityDerivatives(pm, data, fid, rf)
            theirs = _ours(pv_dq, pmap.P)
            if ref == "local_world_aligned":
                # Pinocchio's is the world derivative moved to the frame's origin, without
                # the origin's own motion: ours adds w x dp/dq (dp/dq: the point Jacobian)
                w = jaxdyn.frame_velocity(model, q, qd, target, reference=ref)[:3]
                Jp = jaxdyn.point_jacobian(model, q, target)
                theirs = theirs + np.concatenate([np.zeros((3, model.nv)),
                                                  np.cross(w, Jp.T).T])
            np.testing.assert_allclose(dv_dq, theirs, atol=1e-9)
            np.testing.assert_allclose(dv_dqd, _ours(pv_dv, pmap.P), atol=1e-9)
            np.testing.assert_allclose(dv_dqd, jaxdyn.frame_jacobian(model, q, target,
                                                                     reference=ref), atol=1e-12)
            if ref == "local_world_aligned":
                continue  # jaxdyn's LWA acceleration is classical, Pinocchio's spatial
            da = jaxdyn.frame_acceleration_derivatives(model, q, qd, qdd, target,
                                                       reference=ref)
            pa = pin.getFrameAccelerationDerivatives(pm, data, fid, rf)
            # Pinocchio returns (dv_dq, da_dq, da_dv, da_da)
            for ours, theirs in zip(da, pa[1:]):
                np.testing.assert_allclose(ours, _ours(theirs, pmap.P), atol=1e-8)
