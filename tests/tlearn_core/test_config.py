"""Config dataclasses: the report's defaults (section 4) and validation with clear messages."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tlearn_core import DynaQConfig, QConfig, TConfig, TD0Config

ALL = [TConfig, QConfig, DynaQConfig, TD0Config]


def test_t_config_defaults_are_the_reports():
    c = TConfig()
    assert (c.alpha, c.gamma, c.epsilon, c.kappa, c.on_policy) == (0.5, 0.85, 0.1, 0.75, False)


@pytest.mark.parametrize("cls", [QConfig, DynaQConfig, TD0Config])
def test_baseline_defaults_are_the_reports(cls):
    c = cls()
    assert (c.alpha, c.gamma, c.epsilon) == (0.5, 0.85, 0.1)


def test_q_and_dyna_extra_defaults():
    assert QConfig().q_init == 0.0
    assert DynaQConfig().q_init == 0.0 and DynaQConfig().planning_steps == 10


@pytest.mark.parametrize("bad", [2.0, -0.1, 1.0000001, math.nan, math.inf, -math.inf, "0.5",
                                 True, None, [0.5]])
@pytest.mark.parametrize("name", ["alpha", "gamma", "epsilon"])
@pytest.mark.parametrize("cls", ALL)
def test_rate_fields_reject_bad_values_naming_field_and_range(cls, name, bad):
    with pytest.raises(ValueError) as err:
        cls(**{name: bad})
    msg = str(err.value)
    assert msg.startswith(name + " must ")
    assert "[0.0, 1.0]" in msg  # every rejection of a rate states the allowed range
    assert repr(bad) in msg     # and the value it got


@pytest.mark.parametrize("bad", [1.5, -0.01, math.nan, "0.75", True])
def test_kappa_rejects_bad_values(bad):
    with pytest.raises(ValueError, match=r"kappa must .*\[0\.0, 1\.0\]"):
        TConfig(kappa=bad)


@pytest.mark.parametrize("bad", [1, 0, "yes", None])
def test_on_policy_must_be_a_bool(bad):
    with pytest.raises(ValueError, match="on_policy must be true or false"):
        TConfig(on_policy=bad)


@pytest.mark.parametrize("bad", [1.5, -1, 10_001, "10", True, 10.0])
def test_planning_steps_must_be_a_whole_number_in_range(bad):
    with pytest.raises(ValueError, match=r"planning_steps must .*\[0, 10000\]"):
        DynaQConfig(planning_steps=bad)


@pytest.mark.parametrize("cls", [QConfig, DynaQConfig])
@pytest.mark.parametrize("bad", [math.inf, math.nan, 2e6, -2e6])
def test_q_init_rejects_non_finite_and_out_of_range(cls, bad):
    with pytest.raises(ValueError, match="q_init must"):
        cls(q_init=bad)


@pytest.mark.parametrize("cls", ALL)
def test_range_ends_are_allowed(cls):
    for name in ("alpha", "gamma", "epsilon"):
        assert getattr(cls(**{name: 0.0}), name) == 0.0
        assert getattr(cls(**{name: 1.0}), name) == 1.0
        assert getattr(cls(**{name: 1}), name) == 1  # an int is a number


def test_configs_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        TConfig().alpha = 0.1  # type: ignore[misc]


def test_describe_lists_default_range_and_doc():
    d = TConfig.describe()
    assert d["alpha"]["default"] == 0.5 and d["alpha"]["range"] == (0.0, 1.0)
    assert d["kappa"]["default"] == 0.75 and "kappa" in d["kappa"]["doc"]
    assert set(DynaQConfig.describe()) == {"alpha", "gamma", "epsilon", "q_init", "planning_steps"}


@settings(max_examples=100, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True))
def test_alpha_accepted_iff_finite_and_in_unit_interval(x):
    if math.isfinite(x) and 0.0 <= x <= 1.0:
        assert TConfig(alpha=x).alpha == x
    else:
        with pytest.raises(ValueError, match=r"alpha must be in \[0\.0, 1\.0\]"):
            TConfig(alpha=x)
