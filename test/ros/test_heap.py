"""heap.settle: a reference cycle that is garbage is collected, not frozen; what is alive is
frozen (the collector no longer visits it) and still freed by reference counting (anchors:
test/localizer/test_settled_heap.py). And FullCollections counts full collections and their
recent pauses."""

from __future__ import annotations

import gc
import weakref

import pytest

from relformer_ros.ros.heap import RECENT_S, FullCollections, release, settle


class Thing:
    pass


@pytest.fixture
def unfrozen():
    yield
    gc.unfreeze()  # what a test froze goes back to the collector for the rest of the session


def test_settle_collects_cycles_then_freezes_what_lives(unfrozen):
    garbage = Thing()
    garbage.me = garbage  # a cycle: only the collector frees it
    gone = weakref.ref(garbage)
    del garbage
    kept = Thing()
    kept.me = kept
    before = gc.get_freeze_count()
    frozen, seconds = settle()
    assert gone() is None  # collected before the freeze, not kept forever
    assert frozen > before and seconds >= 0.0  # (a frozen object freed since is no longer counted)
    assert not any(o is kept for o in gc.get_objects())  # frozen: never visited
    # a frozen object without a cycle is still freed when nothing refers to it
    plain = Thing()
    settle()
    freed = weakref.ref(plain)
    del plain
    assert freed() is None


def test_release_hands_frozen_cycles_back_to_the_collector(unfrozen):
    held = Thing()
    held.me = held
    gone = weakref.ref(held)
    settle()
    del held  # a frozen cycle: no collection reaches it
    gc.collect()
    assert gone() is not None
    release()
    assert gc.get_freeze_count() == 0
    gc.collect()
    assert gone() is None


def test_full_collections_are_counted_with_their_pauses():
    collections = FullCollections()
    collections.install()
    collections.install()  # once only
    gc.disable()  # only the collections the test asks for
    try:
        assert gc.callbacks.count(collections._callback) == 1
        gc.collect(0)  # a young collection is not a full one
        assert collections.count == 0 and collections.longest_recent_s() == 0.0
        gc.collect()
        gc.collect()
        assert collections.count == 2
        longest = collections.longest_recent_s()
        assert longest > 0.0
        assert collections.longest_recent_s(now=1e12) == 0.0  # older than RECENT_S
        assert f"2 full collections, longest {longest * 1e3:.0f} ms" in collections.describe()
        assert f"in the last {RECENT_S:.0f} s" in collections.describe()
    finally:
        gc.enable()
        collections.close()
    gc.collect()
    assert collections.count == 2 and collections._callback not in gc.callbacks
