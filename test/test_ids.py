"""REP-155 short ids and their base-26 wire code."""
import pytest

from mocap_nodes.core.errors import InputValueError
from mocap_nodes.core.ids import MAX_CODE, IdGenerator, decode_id, encode_id, is_valid_id


@pytest.mark.parametrize("s,code", [("aaaaa", 0), ("aaaab", 1), ("aaaba", 26), ("baaaa", 26 ** 4),
                                    ("zzzzz", 26 ** 5 - 1), ("abcde", ((0 * 26 + 1) * 26 + 2) * 26 * 26 + 3 * 26 + 4)])
def test_encode_decode_known(s, code):
    assert encode_id(s) == code
    assert decode_id(code) == s


def test_roundtrip_many():
    gen = IdGenerator(seed=3)
    for _ in range(500):
        s = gen.new()
        assert is_valid_id(s)
        assert decode_id(encode_id(s)) == s
    assert MAX_CODE < 2 ** 32


@pytest.mark.parametrize("bad", ["abcd", "abcdef", "ABCDE", "abcd1", "", None, 12345])
def test_encode_rejects(bad):
    with pytest.raises(InputValueError):
        encode_id(bad)


@pytest.mark.parametrize("bad", [-1, 26 ** 5, "x", None])
def test_decode_rejects(bad):
    with pytest.raises(InputValueError):
        decode_id(bad)


def test_generator_seeded_unique_and_avoids_taken():
    a = [IdGenerator(seed=7).new() for _ in range(1)]
    b = [IdGenerator(seed=7).new() for _ in range(1)]
    assert a == b
    gen = IdGenerator(seed=11)
    ids = [gen.new() for _ in range(2000)]
    assert len(set(ids)) == len(ids)
    first = IdGenerator(seed=5).new()
    assert IdGenerator(seed=5).new(taken=[first]) != first


def test_generator_remembers_a_bounded_history_at_constant_cost():
    """IdGenerator(remember=N): no repeat within the last N ids, memory bounded by N (a
    node on a busy site issues ids for weeks), and the cost of an id independent of the
    history (it copied the whole set per id: 17 ms at 100k ids, 0.5 s at 1M; not timed here)."""
    gen = IdGenerator(seed=2, remember=50)
    ids = [gen.new() for _ in range(400)]
    for k in range(len(ids) - 50):
        assert ids[k] not in ids[k + 1:k + 51]            # none among the next 50
    assert len(gen._issued) == 50 == len(gen._order)
    same = IdGenerator(seed=2, remember=10 ** 6)           # the history does not change the draws
    assert [same.new() for _ in range(400)] == ids
    for bad in (0, True, 2.0):
        with pytest.raises(InputValueError):
            IdGenerator(remember=bad)


def test_person_roster_admits_evicts_and_forgets_by_frames_and_stamps():
    from mocap_nodes.core.ids import FORGET_MIN_FRAMES, PersonRoster
    S = 1_000_000_000
    r = PersonRoster(max_persons=2, forget_after_s=1.0)
    r.begin_frame()
    assert r.admit("aaaaa", ["aaaaa", "bbbbb", "ccccc"]) == (True, None)
    assert r.admit("bbbbb", ["aaaaa", "bbbbb", "ccccc"]) == (True, None)
    assert r.admit("ccccc", ["aaaaa", "bbbbb", "ccccc"]) == (False, None)   # all places taken by this frame
    r.seen("aaaaa", 0)
    r.seen("bbbbb", 0)
    r.begin_frame()
    r.seen("bbbbb", S // 30)
    r.begin_frame()
    assert r.admit("ccccc", ["ccccc"]) == (True, "aaaaa")                    # seen longest ago (by frame)
    assert sorted(r) == ["bbbbb", "ccccc"] and "aaaaa" not in r and len(r) == 2
    # forgetting: more than forget_after_s of stamps AND missing from FORGET_MIN_FRAMES frames
    r.seen("ccccc", 10 * S)               # a stray stamp far ahead: bbbbb missing from 1 frame only
    assert r.forget(10 * S) == []
    for k in range(FORGET_MIN_FRAMES - 1):
        r.begin_frame()
        r.seen("ccccc", 10 * S + k)
    assert r.forget(10 * S + 1) == ["bbbbb"] and list(r) == ["ccccc"]
    # a bag loop: stamps back by more than forget_after_s also forget (after 3 frames)
    r.begin_frame()
    assert r.admit("ddddd", ["ddddd"]) == (True, None)
    r.seen("ddddd", 0)
    assert r.forget(0) == []
    for _ in range(FORGET_MIN_FRAMES):
        r.begin_frame()
        r.seen("ddddd", 0)
    assert r.forget(0) == ["ccccc"]
    # admitted but never seen (its state failed to build): forgotten after the frames alone
    r.begin_frame()
    r.admit("eeeee", ["eeeee"])
    for _ in range(FORGET_MIN_FRAMES):
        r.begin_frame()
        r.seen("ddddd", 0)
    assert r.forget(0) == ["eeeee"]
