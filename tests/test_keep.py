"""`dualcl keep RUN DEST`: the kept copy of a run resumes as the run itself would (bitwise), the
checkpoint is copied only when it matches its recorded SHA-256, and DEST is replaced whole."""
import pytest
from run_compare import same_tree
from test_curriculum_training import PER_ITER, _cfg, _rows

from dualcl.train.checkpoint import load_checkpoint
from dualcl.train.keep import keep_run


def test_a_kept_run_resumes_as_the_uninterrupted_run(tmp_path):
    from dualcl.train.trainer import train
    train(_cfg(frames=4 * PER_ITER), tmp_path / "a", progress=False)
    train(_cfg(frames=2 * PER_ITER), tmp_path / "b", progress=False)
    assert (tmp_path / "b" / "tb").is_dir()
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / "stale.txt").write_text("from an older keep")
    out = keep_run(tmp_path / "b", tmp_path / "kept")
    assert out["frames"] == 2 * PER_ITER
    kept = tmp_path / "kept"
    assert not (kept / "stale.txt").exists() and not (kept / "tb").exists() and not (kept / "phases").exists()
    assert not (kept / ".lock").exists() and (kept / "config.yaml").exists()
    train(_cfg(frames=4 * PER_ITER), kept, resume=True, progress=False)
    (ta, _), (tk, mk) = load_checkpoint(tmp_path / "a"), load_checkpoint(kept)
    assert mk["counters"]["frames"] == 4 * PER_ITER
    assert same_tree(ta, tk)  # weights, envs, archive, phase: bitwise
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    assert strip(_rows(tmp_path / "a" / "curriculum.csv")) == strip(_rows(kept / "curriculum.csv"))


def test_keep_refuses_a_corrupt_checkpoint_and_leaves_dest_alone(tmp_path):
    from dualcl.train.trainer import train
    train(_cfg(frames=PER_ITER), tmp_path / "r", progress=False)
    keep_run(tmp_path / "r", tmp_path / "kept")
    before = (tmp_path / "kept" / "checkpoint.pt").read_bytes()
    ckpt = tmp_path / "r" / "checkpoint.pt"
    data = bytearray(ckpt.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte
    ckpt.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="checkpoint.pt"):
        keep_run(tmp_path / "r", tmp_path / "kept")
    assert (tmp_path / "kept" / "checkpoint.pt").read_bytes() == before
    with pytest.raises(FileNotFoundError, match="nope"):
        keep_run(tmp_path / "nope", tmp_path / "k2")
    with pytest.raises(ValueError, match="inside it"):
        keep_run(tmp_path / "kept", tmp_path / "kept" / "sub")
