"""numba_cache._quick_flags: numba's compile options hash and compare as numba's own code says they do
(the hash from the option names, equality from every value with the defaults filled in), only faster."""
from numba.core.compiler import Flags

from physkel.dynamics import numba_cache  # noqa: F401 - installs the quick hash and equality
from numba.core import targetconfig


def _numba_eq(a, b):
    return a.values() == b.values()


def test_the_quick_hash_and_equality_agree_with_numbas_definitions():
    assert getattr(targetconfig.TargetConfig, "_physkel_quick", False)
    plain = Flags()
    wrapperless = Flags()
    wrapperless.no_cpython_wrapper = True
    defaults_set = Flags()
    defaults_set.nrt = Flags.options["nrt"].default       # set explicitly to its default: still equal
    copied = Flags(wrapperless)
    pairs = [(a, b) for a in (plain, wrapperless, defaults_set, copied) for b in (plain, wrapperless, defaults_set,
                                                                                   copied)]
    for a, b in pairs:
        assert (a == b) == _numba_eq(a, b)
        assert hash(a) == hash(tuple(sorted(a.values())))
    assert plain == defaults_set and plain != wrapperless and wrapperless == copied
    assert len({plain: 1, defaults_set: 2, wrapperless: 3}) == 2
