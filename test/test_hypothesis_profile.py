"""The suite's property tests are deterministic unless asked otherwise (test/conftest.py)."""
from hypothesis import given, settings
from hypothesis import strategies as st

SEEN = []


@settings(max_examples=25)
@given(st.floats(allow_nan=True, allow_infinity=True))
def _draws(x):
    SEEN.append(repr(x))


def test_default_profile_is_derandomized_without_a_database(request):
    if request.config.getoption("hypothesis_profile", None) not in (None, "ci"):
        return      # an explicit --hypothesis-profile run: nothing to check
    assert settings.default.derandomize is True and settings.default.database is None
    # the same examples, in the same order, every time
    SEEN.clear()
    _draws()
    first = list(SEEN)
    SEEN.clear()
    _draws()
    assert first == SEEN and len(first) == 25
