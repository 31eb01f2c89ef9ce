"""The numpy <-> message conversion module: exact round trips, zero-copy reads, refusals."""
import array
import time

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from destruction_sim.messages import conversions as cv
from destruction_sim_msgs.msg import DustGrid, ElementStates


def test_round_trip_through_cdr_is_exact():
    rng = np.random.default_rng(0)
    n = 1000
    pos = rng.normal(size=(n, 3)).astype(np.float32)
    ids = rng.integers(0, 2**32 - 1, n, dtype=np.uint64)
    m = ElementStates(count=n)
    cv.put(m, "positions", pos)
    cv.put(m, "ids", ids)
    cv.put(m, "active", np.ones(n, bool))
    back = deserialize_message(serialize_message(m), ElementStates)
    np.testing.assert_array_equal(cv.get(back, "positions", (-1, 3)), pos)
    np.testing.assert_array_equal(cv.get(back, "ids"), ids.astype(np.uint32))
    assert cv.get(back, "active").dtype == np.uint8 and cv.get(back, "active").sum() == n


def test_get_is_a_read_only_view_without_copy():
    m = ElementStates()
    cv.put(m, "radii", np.arange(5, dtype=np.float64))
    v = cv.get(m, "radii")
    assert isinstance(m.radii, array.array) and m.radii.typecode == "f"
    assert not v.flags.writeable
    m.radii[2] = 42.0                      # the view sees the message's own buffer
    assert v[2] == 42.0


def test_float64_is_cast_to_float32_field():
    m = ElementStates()
    cv.put(m, "positions", np.array([[1.0, 2.0, 1e-9]]))
    assert m.positions.typecode == "f" and len(m.positions) == 3


def test_refuses_values_that_do_not_fit():
    m = ElementStates()
    with pytest.raises(cv.ConversionError, match="ids"):
        cv.put(m, "ids", np.array([-1, 2]))
    with pytest.raises(cv.ConversionError, match="non-finite"):
        cv.put(m, "ids", np.array([np.nan]))
    with pytest.raises(cv.ConversionError, match="no field"):
        cv.put(m, "nope", np.zeros(3))
    with pytest.raises(cv.ConversionError, match="not a numeric sequence"):
        cv.put(m, "count", np.zeros(3))
    with pytest.raises(cv.ConversionError, match=r"cannot be laid out"):
        cv.put(m, "positions", np.zeros(4))
        cv.get(m, "positions", (-1, 3))


def test_check_count_names_the_bad_field():
    m = ElementStates(count=2)
    cv.put(m, "positions", np.zeros(5))
    with pytest.raises(cv.ConversionError, match="positions has 5 values, expected 3"):
        cv.check_count(m, {"positions": 3})


def test_uint8_data_field_of_dust_grid():
    g = DustGrid()
    d = np.arange(64, dtype=np.uint8).reshape(4, 4, 4)
    cv.put(g, "data", d)
    np.testing.assert_array_equal(cv.get(g, "data", (4, 4, 4)), d)


def test_bulk_conversion_beats_elementwise():
    """Not a timing threshold on the machine: the ratio of two ways on the same data."""
    a = np.random.default_rng(1).normal(size=300_000).astype(np.float32)
    m = ElementStates()
    t0 = time.perf_counter(); cv.put(m, "positions", a); fast = time.perf_counter() - t0
    t0 = time.perf_counter(); array.array("f", a); slow = time.perf_counter() - t0
    assert fast < slow
