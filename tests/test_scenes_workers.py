"""`sp-motion scenes generate --workers K`: scenes rendered as Ray tasks give the serial run's
files byte for byte (every file, index.json included); bad worker arguments are one line."""

import pytest

from perception.scenes import generate_dataset
from sp_motion.cli import main


def _tree(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_workers_2_write_the_serial_files(tmp_path, capsys):
    serial, par = tmp_path / "serial", tmp_path / "ray"
    assert generate_dataset(serial, 3, seed=7, width=160, height=120, labelme=True, meshes=True, clean_depth=True,
                            progress=False) == ["00000", "00001", "00002"]
    assert main(["scenes", "generate", "--n", "3", "--seed", "7", "--width", "160", "--height", "120", "--labelme",
                 "--meshes", "--clean-depth", "--workers", "2", "--no-progress", "--out", str(par)]) == 0
    assert "wrote 3 scenes" in capsys.readouterr().out
    a, b = _tree(serial), _tree(par)
    assert sorted(a) == sorted(b) and len(a) > 3 * 8
    assert [k for k in a if a[k] != b[k]] == []


@pytest.mark.parametrize("extra,expect", [(["--workers", "0"], "--workers must be >= 1"),
                                          (["--workers", "2", "--ray-address", "auto"], "give one"),
                                          (["--ray-address", "nohost"], "--ray-address")])
def test_cli_bad_workers(extra, expect, tmp_path, capsys):
    out = tmp_path / "s"
    rc = main(["scenes", "generate", "--n", "1", "--out", str(out), *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and expect in err[0], err
    assert not out.exists()
