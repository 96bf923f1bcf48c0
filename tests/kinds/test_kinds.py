"""The kind descriptor table (tpc_hw.kinds): the FT kind's entry, empty samples, schema text,
merge rules, registration."""

from __future__ import annotations

import numpy as np
import pytest

from tpc_hw.kinds import KINDS, STR, Field, Kind, all_kinds, get_kind, register_kind
from tpc_hw.kinds.force_torque import ForceTorque, WrenchFrame
from tpc_hw.samples import PAD_NAMES, Stamp, Status, TouchFrame


def test_the_ft_kind_is_registered_with_its_protocol_sample_and_methods() -> None:
    kinds = all_kinds()
    ft = kinds["ft"]
    assert ft is get_kind("ft")
    assert ft.protocol is ForceTorque and ft.sample_type is WrenchFrame
    assert ft.merge == "latest"
    assert "calibrate_offset" in ft.methods
    assert [f.name for f in ft.fields] == ["force", "torque", "frame"]


def test_the_empty_ft_sample_is_waiting_with_nan_arrays() -> None:
    s = get_kind("ft").empty()
    assert s.stamp.status is Status.WAITING_FOR_FIRST_READ and s.stamp.seq == -1
    assert s.force.shape == (3,) and s.torque.shape == (3,)
    assert np.all(np.isnan(s.wrench))


def test_schema_text_is_generated_from_the_fields_with_units() -> None:
    text = get_kind("ft").schema_text()
    assert text.startswith("WrenchFrame (ft):")
    assert "  force: <f8 (3) [N]" in text
    assert "  torque: <f8 (3) [N.m]" in text
    assert "  frame: str (1)" in text


TOUCH = Kind(
    name="touch_test", protocol=object, sample_type=TouchFrame,
    fields=(Field("du", "<f8", ("p",), "px"), Field("dv", "<f8", ("p",), "px"),
            Field("contact", "?", ("p",)), Field("pads", STR, ("p",))),
    merge="sum", summed=("du", "dv"))


def test_a_sum_kind_adds_the_summed_fields_and_keeps_the_rest_newest() -> None:
    a = TouchFrame(Stamp(1, 10), np.ones(5), np.full(5, 2.0), np.zeros(5, bool), PAD_NAMES)
    b = TouchFrame(Stamp(2, 20), np.full(5, 3.0), np.ones(5), np.ones(5, bool), PAD_NAMES)
    m = TOUCH.merge_samples(a, b)
    assert m.stamp == b.stamp
    np.testing.assert_array_equal(m.du, np.full(5, 4.0))
    np.testing.assert_array_equal(m.dv, np.full(5, 3.0))
    np.testing.assert_array_equal(m.contact, np.ones(5, bool))


def test_the_generic_empty_sample_uses_the_shared_sizes() -> None:
    s = TOUCH.empty(sizes={"p": 5})
    assert np.all(np.isnan(s.du)) and s.du.shape == (5,)
    assert s.contact.dtype == bool and not s.contact.any()
    assert s.pads == ("",) * 5
    with pytest.raises(ValueError, match="needs the size 'p'"):
        TOUCH.empty()


def test_registration_refuses_a_taken_name_and_bad_descriptors() -> None:
    with pytest.raises(ValueError, match="already registered"):
        register_kind(Kind("ft", object, WrenchFrame, ()))
    with pytest.raises(ValueError, match="summed"):
        Kind("x", object, TouchFrame, (Field("du", "<f8", ("p",)),), merge="sum")
    with pytest.raises(ValueError, match="duplicate"):
        Kind("x", object, TouchFrame, (Field("du", "<f8", (3,)), Field("du", "<f8", (3,))))
    with pytest.raises(ValueError, match="shape"):
        Field("du", "<f8", (-1,))
    with pytest.raises(KeyError, match="known"):
        get_kind("no_such_kind")
    assert "touch_test" not in KINDS
