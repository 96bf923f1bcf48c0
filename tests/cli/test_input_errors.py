"""Every bad input to the command line: one line naming the file (and key) and what was
expected, exit code 2, no traceback (issue 12, finding 8).

``main()`` is what the ``tpc-hw`` console script runs; an exception escaping it (a traceback)
fails the test. Each case is a file or argument a user can really hand the tool.
"""

from __future__ import annotations

import socket
import zipfile
from pathlib import Path

import numpy as np
import pytest

from tests.policy.conftest import make_demos
from tpc_hw.cli import main
from tpc_hw.policy.dataset import Dataset
from tpc_hw.policy.tpc import derive
from tpc_hw.store import load_arrays, save_arrays

ARM = '[devices.right_arm]\nbackend = "sim.arm"\nside = "right"\n'


def _one_error(capsys, argv: list[str], *needles: str) -> str:
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"tpc-hw {argv[0]}: error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, err
    return err


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("inputs")
    ds = Dataset.from_demonstrations(make_demos(3, 60), n_points=40)
    ds.save(d / "data.npz")
    derive(ds, k_range=range(2, 3)).save(d / "policy.npz")
    return d


# -- rig files ------------------------------------------------------------------------------------
@pytest.mark.parametrize("section", ["rig", "control", "transport"])
def test_a_section_that_is_not_a_table(tmp_path, capsys, section):
    rig = tmp_path / "rig.toml"
    rig.write_text(f"{section} = 5\n{ARM}")
    _one_error(capsys, ["rig", "check", str(rig)], str(rig), f"key '{section}'", "table")


def test_a_rig_file_that_is_not_utf8(tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_bytes(b'[rig]\nname = "caf\xe9"\n' + ARM.encode())
    _one_error(capsys, ["rig", "check", str(rig)], str(rig), "UTF-8")


def test_a_negative_seed_is_refused_by_rig_check_and_serve(tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_text(f"[rig]\nseed = -1\n{ARM}")
    _one_error(capsys, ["rig", "check", str(rig)], "key 'rig.seed'", "-1")
    _one_error(
        capsys,
        ["serve", "right_arm", "--rig", str(rig), "--listen", "tcp/127.0.0.1:9", "--max-s", "1"],
        "key 'rig.seed'",
    )


# -- stored policies and datasets -----------------------------------------------------------------
def _corrupt(src: Path, dst: Path, how: str) -> Path:
    data = bytearray(src.read_bytes())
    if how == "empty":
        data = bytearray()
    elif how == "truncated":
        data = data[: len(data) // 2]
    elif how == "tail-cut":  # central directory intact-looking start, end gone
        data = data[:-30]
    elif how == "bit-flip":  # a byte inside the first member's data: CRC error on read
        with zipfile.ZipFile(src) as z:
            info = z.infolist()[-1]
        data[info.header_offset + 30 + len(info.filename) + 60] ^= 0x40
    dst.write_bytes(bytes(data))
    return dst


@pytest.mark.parametrize("how", ["empty", "truncated", "tail-cut", "bit-flip"])
@pytest.mark.parametrize("kind", ["policy", "dataset"])
def test_a_damaged_npz(files, tmp_path, capsys, how, kind):
    bad = _corrupt(
        files / ("policy.npz" if kind == "policy" else "data.npz"),
        tmp_path / f"bad-{kind}.npz",
        how,
    )
    if kind == "policy":
        argv = ["execute", "--policy", str(bad)]
    else:
        argv = ["derive", str(bad), "--out", str(tmp_path / "p.npz")]
    _one_error(capsys, argv, str(bad))
    assert not (tmp_path / "p.npz").exists()


def _rewrite(
    src: Path,
    dst: Path,
    fmt: str,
    *,
    drop: str = "",
    meta: dict | None = None,
    raw_meta: str | None = None,
    replace: dict | None = None,
) -> Path:
    m, arrays = load_arrays(src, fmt, 99)
    arrays = dict(arrays)
    m = {k: v for k, v in dict(m).items() if k not in ("format", "version")}
    if drop in arrays:
        del arrays[drop]
    m.pop(drop, None)
    m.update(meta or {})
    arrays.update(replace or {})
    save_arrays(dst, fmt, 1, arrays, m)
    if raw_meta is not None:  # a __meta__ that is not JSON
        with np.load(dst) as z:
            a = {k: z[k] for k in z.files}
        a["__meta__"] = np.array(raw_meta)
        np.savez(dst, **a)
    return dst


POLICY_CASES = {
    "missing array": {"drop": "means"},
    "missing meta key": {"drop": "duration_s"},
    "meta not JSON": {"raw_meta": "{not json"},
    "meta of the wrong type": {"meta": {"gmm": "nope"}},
    "array of the wrong shape": {"replace": {"means": np.zeros((2, 3))}},
    "bad value": {"meta": {"duration_s": "soon"}},
}


@pytest.mark.parametrize("case", sorted(POLICY_CASES))
def test_a_policy_with_wrong_contents(files, tmp_path, capsys, case):
    bad = _rewrite(files / "policy.npz", tmp_path / "bad.npz", "tpc-policy", **POLICY_CASES[case])
    _one_error(capsys, ["execute", "--policy", str(bad)], str(bad))


DATASET_CASES = {
    "missing array": {"drop": "points"},
    "missing meta key": {"drop": "n_points"},
    "meta not JSON": {"raw_meta": "[1, 2"},
    "array of the wrong shape": {"replace": {"points": np.zeros(5)}},
    "index out of range": {"replace": {"source_index": np.array([99])}},
}


@pytest.mark.parametrize("case", sorted(DATASET_CASES))
def test_a_dataset_with_wrong_contents(files, tmp_path, capsys, case):
    bad = _rewrite(files / "data.npz", tmp_path / "bad.npz", "tpc-dataset", **DATASET_CASES[case])
    _one_error(capsys, ["derive", str(bad), "--out", str(tmp_path / "p.npz")], str(bad))


def test_out_naming_a_directory(files, tmp_path, capsys):
    out = tmp_path / "adir"
    out.mkdir()
    _one_error(
        capsys,
        ["derive", str(files / "data.npz"), "--out", str(out), "--k-max", "2"],
        str(out),
        "directory",
    )
    assert list(out.iterdir()) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["adir"]


def test_a_policy_file_that_is_a_directory(tmp_path, capsys):
    _one_error(capsys, ["execute", "--policy", str(tmp_path)], str(tmp_path), "directory")


# -- labels ---------------------------------------------------------------------------------------
def test_a_labels_file_whose_header_lacks_n_taxels(tmp_path, capsys):
    bad = tmp_path / "touches.jsonl"
    bad.write_text('{"format": "tpc-hw.skin-recording", "version": 1, "classes": []}\n')
    _one_error(
        capsys,
        ["calibrate", "skin-model", str(bad), "--out", str(tmp_path / "m.npz")],
        str(bad),
        "n_taxels",
    )
    _one_error(
        capsys, ["label", "--out", str(bad), "--scripted", "--no-move"], str(bad), "n_taxels"
    )


# -- serve arguments ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "args,key",
    [
        (["--rate", "-5"], "--rate"),
        (["--rate", "nan"], "--rate"),
        (["--rate", "inf"], "--rate"),
        (["--rate", "0"], "--rate"),
        (["--watchdog", "-1"], "--watchdog"),
        (["--watchdog", "nan"], "--watchdog"),
    ],
)
def test_serve_refuses_a_bad_rate_or_watchdog(capsys, args, key):
    _one_error(
        capsys,
        ["serve", "right_arm", "--listen", "tcp/127.0.0.1:9", "--max-s", "1", *args],
        f"'{key}'",
        "finite number > 0",
    )


def test_serve_refuses_the_same_device_twice(capsys):
    _one_error(
        capsys,
        ["serve", "right_arm", "right_arm", "--listen", "tcp/127.0.0.1:9", "--max-s", "1"],
        "'right_arm' named twice",
    )


def test_serve_on_a_port_in_use(capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        ep = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        _one_error(capsys, ["serve", "right_arm", "--listen", ep, "--max-s", "1"], ep, "in use")
