"""The packing cache proves its content (issue 36, items 5, 10, 11).

Oracle: a packing read from the cache, or prepared again after a damaged entry, is bit
for bit the uncached preparation; a damaged entry is one line on stderr naming it; an
entry whose arrays would send a kernel out of bounds is refused before any kernel sees
it; a cache that cannot be written is one line and the run goes on uncached."""
import errno
import importlib
import os
import signal
import zipfile

import numpy as np
import pytest

from rev import BondParams, ParticleParams, prepare

prep = importlib.import_module("rev.prepare")  # the module (rev.prepare is its function)
from rev.state import Assembly, check_state_arrays

SCENE = dict(particles=ParticleParams(n_particles=30), bonds=BondParams(chi_star=2.0),
             sigma0=20e6)


@pytest.fixture(scope="module")
def fresh():
    """Seeds 1 and 2 prepared without a cache."""
    return {seed: prepare(seed=seed, cache=False, **SCENE) for seed in (1, 2)}


def key_of(seed):
    p = SCENE["particles"]
    from rev import ContactParams, DynamicsParams, ServoParams
    return prep.cache_key(p, ContactParams(), SCENE["bonds"], DynamicsParams(), ServoParams(),
                          SCENE["sigma0"], seed)


@pytest.fixture
def cache(tmp_path, monkeypatch, fresh):
    """A cache folder holding the entries of seeds 1 and 2 (written by prepare)."""
    monkeypatch.setenv("FE2DEM_CACHE", str(tmp_path))
    prep._said.clear()
    for seed, a in fresh.items():
        prep.store_entry(a, str(tmp_path / f"rev-{key_of(seed)}.npz"), key_of(seed))
    return tmp_path


def entry(cache, seed):
    return cache / f"rev-{key_of(seed)}.npz"


def rewrite(path, key, **changes):
    """Rewrite the entry at ``path`` with some arrays changed and a digest that matches
    (a damage the digest cannot see: only the array checks can)."""
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files if not k.startswith("cache_")}
    arrays.update(changes)
    arrays["cache_digest"] = np.array(prep.content_digest(key, arrays))
    arrays["cache_key"] = np.array(key)
    np.savez(path, **arrays)


def test_an_entry_is_read_back_bitwise_and_carries_its_key_and_digest(cache, fresh, capsys):
    a = prepare(seed=1, **SCENE)
    assert a.bitwise_equal(fresh[1])
    with np.load(entry(cache, 1)) as data:
        assert str(data["cache_key"]) == key_of(1) and len(str(data["cache_digest"])) == 64
    assert capsys.readouterr().err == ""


def flip(path):
    """One bit of the positions' bytes flipped in the file."""
    raw = bytearray(path.read_bytes())
    with np.load(path) as data:
        at = raw.find(data["pos"].tobytes())
    assert at > 0
    raw[at + 100] ^= 0x01
    path.write_bytes(bytes(raw))


DAMAGES = {
    "truncated": lambda p: p.write_bytes(p.read_bytes()[:len(p.read_bytes()) // 2]),
    "bit-flipped": flip,
    "zeroed": lambda p: p.write_bytes(bytes(p.stat().st_size)),
    "empty": lambda p: p.write_bytes(b""),
    "/dev/zero": lambda p: (p.unlink(), p.symlink_to("/dev/zero")),
    "a folder": lambda p: (p.unlink(), p.mkdir()),
    "copied over": lambda p: p.write_bytes(p.with_name(f"rev-{key_of(2)}.npz").read_bytes()),
}


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_damaged_entry_is_refused_by_the_reader(damage, cache):
    path = entry(cache, 1)
    DAMAGES[damage](path)
    with pytest.raises(prep.DamagedEntry):
        prep.load_entry(str(path), key_of(1))


def test_an_entry_edited_without_its_digest_is_refused(cache):
    """A change of one value with the digest left as it was (a bit flip inside an
    array, through the .npz's CRC)."""
    path = entry(cache, 1)
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["pos"] = arrays["pos"].copy()
    arrays["pos"][3, 1] = np.nextafter(arrays["pos"][3, 1], 1.0)
    np.savez(path, **arrays)
    with pytest.raises(prep.DamagedEntry, match="digest"):
        prep.load_entry(str(path), key_of(1))


@pytest.mark.parametrize("name, change, words", [
    ("bond_i", lambda a: np.where(np.arange(a.size) == 0, 2_000_000_000, a).astype(np.int32),
     "bond_i' holds particle index 2000000000"),
    ("pair_j", lambda a: np.full_like(a, 1_000_000), "pair_j' holds particle index 1000000"),
    ("bond_j", lambda a: np.where(np.arange(a.size) == 1, -1, a).astype(np.int32),
     "bond_j' holds particle index -1"),
    ("radius", lambda a: a[:5], "'mass' is float64 \\(30,\\), valid is float64 \\(5,\\)"),
    ("bond_i", lambda a: a.astype(np.float64), "bond_i' is float64"),
    ("tang", lambda a: a[:-1], "'tang' is float64"),
    ("bond_mode", lambda a: np.full_like(a, 7), "bond_mode"),
    ("h", lambda a: -a, "'h'"),
])
def test_arrays_no_kernel_may_see_are_refused_even_under_a_matching_digest(
        name, change, words, cache, fresh):
    """bond_i = 2e9 or pair_j = 1e6 was a SIGSEGV, radius cut to 5 entries a double free
    (issue 36, item 10): refused here, before any kernel runs."""
    path = entry(cache, 1)
    rewrite(path, key_of(1), **{name: change(getattr(fresh[1], name))})
    with pytest.raises(prep.DamagedEntry, match=words):
        prep.load_entry(str(path), key_of(1))


def test_a_consistent_state_passes_the_array_checks(fresh):
    for a in fresh.values():
        check_state_arrays({k: v for k, v in a.state_dict().items() if k != "meta_json"})


def test_a_swapped_cache_is_prepared_again_and_says_so(cache, fresh, capsys):
    """Two entries swapped: each holds the other's key; both are prepared again, each
    bitwise its own uncached preparation, each said once, and replaced by a valid entry."""
    one, two = entry(cache, 1), entry(cache, 2)
    tmp = cache / "swap"
    one.rename(tmp)
    two.rename(one)
    tmp.rename(two)
    for seed in (1, 2):
        a = prepare(seed=seed, **SCENE)
        assert a.bitwise_equal(fresh[seed])
        assert prep.load_entry(str(entry(cache, seed)), key_of(seed)).bitwise_equal(fresh[seed])
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2
    for line, path in zip(err, (one, two)):
        assert line.startswith(f"fe2dem: packing cache entry {path} holds the packing of "
                               f"another key")
        assert line.endswith(": preparing it again")
    assert not list(cache.glob(".rev-*"))  # no temporary file left


def test_a_fifo_entry_is_never_opened_and_is_prepared_again(cache, fresh, capsys):
    path = entry(cache, 1)
    path.unlink()
    os.mkfifo(path)

    def hung(signum, frame):
        raise TimeoutError("prepare blocked on the FIFO")

    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(60)
    try:
        a = prepare(seed=1, **SCENE)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert a.bitwise_equal(fresh[1])
    assert capsys.readouterr().err == (f"fe2dem: packing cache entry {path} is a FIFO: "
                                       f"preparing it again\n")
    assert path.is_file() and not path.is_symlink()  # a valid entry replaced the FIFO
    assert prep.load_entry(str(path), key_of(1)).bitwise_equal(fresh[1])


@pytest.mark.parametrize("kind", ["empty", "a file", "a dangling link"])
def test_a_cache_that_cannot_be_a_folder_runs_uncached_and_says_so(kind, tmp_path, monkeypatch,
                                                                  fresh, capsys):
    target = tmp_path / "cache"
    if kind == "a file":
        target.write_text("mine\n")
    elif kind == "a dangling link":
        target.symlink_to(tmp_path / "nowhere")
    monkeypatch.setenv("FE2DEM_CACHE", "" if kind == "empty" else str(target))
    prep._said.clear()
    before = sorted(p.name for p in tmp_path.iterdir())
    assert prepare(seed=1, **SCENE).bitwise_equal(fresh[1])
    assert prepare(seed=1, **SCENE).bitwise_equal(fresh[1])  # said once per process
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "preparing without a packing cache" in err[0], err
    assert (kind == "empty") or (str(target) in err[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    if kind == "a file":
        assert target.read_text() == "mine\n"


def test_a_read_only_cache_is_read_and_a_failed_write_runs_uncached(cache, fresh, capsys,
                                                                    monkeypatch):
    """The entry of seed 1 is read from a cache that cannot be written; the missing one
    of seed 3 is prepared and used although its write fails (EROFS injected where the
    entry's file is created: root ignores a folder's mode)."""
    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(prep.tempfile, "mkstemp", read_only)
    assert prepare(seed=1, **SCENE).bitwise_equal(fresh[1])
    a = prepare(seed=3, **SCENE)
    assert a.bitwise_equal(prepare(seed=3, cache=False, **SCENE))
    assert capsys.readouterr().err == (f"fe2dem: the packing cache {cache} cannot be written "
                                       f"(Read-only file system): running without caching\n")
    assert sorted(p.name for p in cache.iterdir()) == sorted(
        f"rev-{key_of(s)}.npz" for s in (1, 2))


def test_an_entry_of_other_parameters_under_the_right_key_is_refused(cache, fresh):
    """Belt and braces: an entry whose digest and key match but whose parameters are
    another scene's is not used (prepare checks the parameters it asked for)."""
    other = fresh[1].replace(particles=ParticleParams(n_particles=30, density=2000.0))
    path = entry(cache, 1)
    prep.store_entry(other, str(path), key_of(1))
    a = prepare(seed=1, **SCENE)
    assert a.bitwise_equal(fresh[1]) and a.particles == SCENE["particles"]
    with zipfile.ZipFile(path) as z:
        assert z.testzip() is None
    assert prep.load_entry(str(path), key_of(1)).bitwise_equal(fresh[1])


# --- the REV block of a checkpoint (coupling.rev_points.RevCells.load_state_dict) --------

def test_a_checkpointed_rev_state_is_checked_against_its_packing_before_use():
    """A block whose arrays would send a kernel out of bounds, or that holds another
    packing's state, is refused naming the Gauss point; nothing of the REVs changes, and
    the block as written loads back bitwise."""
    from coupling.rev_points import DIAGNOSTICS, RevCells, RevParams
    params = RevParams(particles=30, realizations=2, seed=1, chi_star=2.0)
    cells = RevCells(params, np.arange(2), 20e6)
    state = cells.state_dict()
    response = {"strain": np.zeros(3), "stress": np.zeros(3), "tangent": np.eye(3),
                "status": np.asarray(0), "diagnostics": np.zeros(len(DIAGNOSTICS))}
    state.update({f"rev1/response/{k}": v for k, v in response.items()})
    before = [p.committed.assembly.copy() for p in cells.points]
    g1 = {k[len("rev1/"):]: v for k, v in state.items() if k.startswith("rev1/")}
    damages = {
        "bond_i": np.where(np.arange(g1["bond_i"].size) == 0, 2_000_000_000,
                           g1["bond_i"]).astype(np.int32),
        "pair_j": np.full_like(g1["pair_j"], 1_000_000),
        "radius": g1["radius"][:5],
        "response/tangent": np.zeros((6, 6)),
    }
    for name, value in damages.items():
        bad = dict(state, **{f"rev1/{name}": value})
        with pytest.raises(ValueError, match="Gauss point 1 is not one of this run"):
            cells.load_state_dict(bad)
        assert all(p.committed.assembly.bitwise_equal(b) for p, b in zip(cells.points, before))
    # Gauss point 1's state in point 0's place: another packing (realisation 1 of 2)
    swapped = dict(state, **{f"rev0/{k}": v for k, v in g1.items()})
    with pytest.raises(ValueError, match="Gauss point 0 .*'radius'"):
        cells.load_state_dict(swapped)
    cells.load_state_dict(state)
    assert all(p.committed.assembly.bitwise_equal(b) for p, b in zip(cells.points, before))
    assert cells.points[0].committed.response is None
    assert cells.points[1].committed.response.status == 0
