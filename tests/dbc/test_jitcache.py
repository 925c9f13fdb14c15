"""dbc.jitcache: a kernel group's numba cache files go when a source it depends on changes."""

from __future__ import annotations

from dbc import jitcache


def _tree(tmp_path):
    root = tmp_path / "pkg"
    (root / "__pycache__").mkdir(parents=True)
    (root / "kern.py").write_text("x = 1\n")
    (root / "dep.py").write_text("C = 2\n")
    return root


def _caches(root):
    files = {
        "kern.f-10.py311.nbi": b"i",
        "kern.f-10.py311.1.nbc": b"c",
        "other.g-3.py311.nbi": b"i",
    }
    for name, data in files.items():
        (root / "__pycache__" / name).write_bytes(data)
    return sorted(p.name for p in (root / "__pycache__").glob("*.nb?"))


def _fresh(monkeypatch, root, stems=("kern",)):
    monkeypatch.setattr(jitcache, "_done", set())
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    jitcache.ensure_fresh("grp", root, [root / "kern.py", root / "dep.py"], stems=stems)


def test_a_changed_dependency_removes_the_groups_cache_files_and_only_theirs(tmp_path, monkeypatch):
    root = _tree(tmp_path)
    _fresh(monkeypatch, root)  # the first look: no stamp yet, so the files go and one is written
    assert (root / "__pycache__" / "grp_jit_stamp.txt").exists()
    _caches(root)
    _fresh(monkeypatch, root)  # nothing changed: the cache stays
    assert sorted(p.name for p in (root / "__pycache__").glob("*.nb?")) == [
        "kern.f-10.py311.1.nbc",
        "kern.f-10.py311.nbi",
        "other.g-3.py311.nbi",
    ]
    (root / "dep.py").write_text("C = 3\n")  # a constant the kernel froze
    _fresh(monkeypatch, root)
    assert sorted(p.name for p in (root / "__pycache__").glob("*.nb?")) == ["other.g-3.py311.nbi"]


def test_once_a_process(tmp_path, monkeypatch):
    root = _tree(tmp_path)
    _fresh(monkeypatch, root)
    _caches(root)
    (root / "dep.py").write_text("C = 4\n")
    jitcache.ensure_fresh("grp", root, [root / "kern.py", root / "dep.py"], stems=("kern",))
    assert len(list((root / "__pycache__").glob("*.nb?"))) == 3  # already looked in this process


def test_the_dbc_group_covers_what_the_lane_freezes(monkeypatch):
    """The lane's kernel inlines the packer's CRC and freezes the ring's and E2E constants."""
    seen = []

    def spy(group, root, sources, stems=()):
        seen.append((group, {p.name for p in sources}, stems))

    monkeypatch.setattr(jitcache, "ensure_fresh", spy)
    jitcache.ensure_fresh_dbc()
    files = {"compiled.py", "e2e.py", "shm.py", "shm_lane.py"}
    assert seen == [("dbc", files, ("compiled", "shm_lane"))]
