"""Name lookups raise one exception type (UnknownNameError: a ModelError and a KeyError) with
close matches and joint hints, not every name; inputs wider than the model's dtype warn."""

import warnings

import jax
import numpy as np
import pytest

import jaxdyn


@pytest.fixture(scope="module")
def panda():
    return jaxdyn.robots.panda(with_hand=True)


LOOKUPS = {
    "body_index": lambda m, name: m.body_index(name),
    "frame_index": lambda m, name: m.frame_index(name),
    "frame_jacobian": lambda m, name: jaxdyn.frame_jacobian(m, jaxdyn.neutral_configuration(m),
                                                            name),
    "center_of_mass": lambda m, name: jaxdyn.center_of_mass(m, jaxdyn.neutral_configuration(m),
                                                            body=name),
}


@pytest.mark.parametrize("lookup", LOOKUPS)
def test_a_joint_name_says_which_body_it_moves(panda, lookup):
    joint = panda.joint_names[3]
    with pytest.raises(jaxdyn.UnknownNameError) as info:
        LOOKUPS[lookup](panda, joint)
    moved = panda.body_names[panda.joint_index(joint)]
    assert f"{joint!r} is a joint; it moves the body {moved!r}" in str(info.value)
    assert isinstance(info.value, jaxdyn.ModelError) and isinstance(info.value, KeyError)


@pytest.mark.parametrize("lookup", LOOKUPS)
def test_a_typo_gets_close_matches_not_every_name(panda, lookup):
    name = panda.body_names[2]
    typo = name[:7] + name[8:]  # one letter dropped: panda_link3 -> panda_lnk3
    with pytest.raises(jaxdyn.UnknownNameError, match=f"did you mean {name!r}") as info:
        LOOKUPS[lookup](panda, typo)
    assert len(str(info.value)) < 200


def test_no_close_match_shows_a_few_names_and_where_all_are(panda):
    with pytest.raises(jaxdyn.UnknownNameError) as info:
        panda.frame_index("zzzz")
    msg = str(info.value)
    assert msg.startswith("no frame named 'zzzz'; the model has ")
    assert "model.frame_names" in msg and "..." in msg and len(msg) < 300
    with pytest.raises(jaxdyn.UnknownNameError, match="no joint named 'panda_link1'"):
        panda.joint_index("panda_link1")


def test_wider_inputs_than_the_model_warn_once_per_call():
    model = jaxdyn.robots.planar_2r(dtype=np.float32)
    q = np.zeros(2)
    with jax.enable_x64():
        with pytest.warns(jaxdyn.checks.DtypeMismatchWarning,
                          match=r"`q`, `qd`, `qdd` are float64 but the model is float32"):
            tau = jaxdyn.inverse_dynamics(model, q, q, q)
        assert tau.dtype == np.float32
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            jaxdyn.inverse_dynamics(model, q.astype(np.float32), q.astype(np.float32),
                                    q.astype(np.float32))
            jaxdyn.inverse_dynamics(model.astype(np.float64), q, q, q)
