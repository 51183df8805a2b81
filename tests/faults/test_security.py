"""Security: weights and configs load without running code, the viewer binds loopback
unless told otherwise, outputs never overwrite an input (not even through a link or
with --force), and nothing in the code base unpickles or evals."""

from __future__ import annotations

import ast
import pathlib
from pathlib import Path

import pytest
import torch
from fault_kit import (
    FaultRecorder,
    assert_clean_exit,
    fault_log_fixture,  # noqa: F401 (the fault_log fixture)
    make_stream,
    replay,
    write_ros2,
)

from jenga_stream.cli import build_parser, main
from jenga_stream.weights_io import load_weights

pytestmark = pytest.mark.faults

ROOT = Path(__file__).resolve().parents[2]
Cap = pytest.CaptureFixture[str]
Patch = pytest.MonkeyPatch


class _Payload:
    """Unpickling this would create a file: proof that code ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        return (pathlib.Path.touch, (self.marker,))


def test_weights_with_a_pickle_payload_do_not_run(
    tmp_path: Path, capfd: Cap, fault_log: FaultRecorder
) -> None:
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"state_dict": {}, "config": {}, "meta": _Payload(marker)}, evil)
    with pytest.raises(ValueError, match="not a jenga-stream weights file"):
        load_weights(evil, "detector")
    assert not marker.exists()
    # through the CLI: one line, exit 2, still nothing ran
    s = make_stream(3)
    src = write_ros2(tmp_path / "in.mcap", s)
    capfd.readouterr()
    rc = main(["replay", str(src), "--detector-weights", str(evil), "--no-progress"])
    err = capfd.readouterr().err
    assert rc == 2 and "cannot load the networks" in err and "Traceback" not in err
    assert not marker.exists()
    fault_log.tried_only()


_BANNED_CALLS = {
    ("pickle", "load"),
    ("pickle", "loads"),
    ("pickle", "Unpickler"),
    ("marshal", "loads"),
    ("yaml", "load"),
    ("yaml", "unsafe_load"),
    ("dill", "load"),
    ("joblib", "load"),
}


def test_no_code_executing_loaders_in_the_code_base() -> None:
    """No eval/exec, no unpickling; torch.load only with weights_only=True; np.load
    never with allow_pickle=True."""
    offenders = []
    for path in sorted(
        [*ROOT.joinpath("jenga_stream").rglob("*.py"), *ROOT.joinpath("recorders").rglob("*.py")]
    ):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                names = [a.name for a in node.names] + [getattr(node, "module", "") or ""]
                if any(n.split(".")[0] in ("pickle", "dill", "marshal", "shelve") for n in names):
                    offenders.append(f"{path}:{node.lineno} imports a pickle module")
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            name = (
                f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            )
            owner = (
                f.value.id if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) else ""
            )
            kw = {k.arg: k.value for k in node.keywords}
            where = f"{path.relative_to(ROOT)}:{node.lineno}"
            if isinstance(f, ast.Name) and name in ("eval", "exec", "__import__"):
                offenders.append(f"{where} calls {name}")
            if (owner, name) in _BANNED_CALLS:
                offenders.append(f"{where} calls {owner}.{name}")
            if owner == "torch" and name == "load":
                wo = kw.get("weights_only")
                if not (isinstance(wo, ast.Constant) and wo.value is True):
                    offenders.append(f"{where} torch.load without weights_only=True")
            if owner in ("np", "numpy") and name == "load":
                ap = kw.get("allow_pickle")
                if ap is not None and not (isinstance(ap, ast.Constant) and ap.value is False):
                    offenders.append(f"{where} np.load with allow_pickle")
    assert offenders == []


def test_the_viewer_binds_loopback_unless_told() -> None:
    parser = build_parser()
    for cmd in (["replay", "x.mcap"], ["live"]):
        args = parser.parse_args([*cmd, "--serve"])
        assert args.bind == "127.0.0.1"
    assert parser.parse_args(["live", "--serve", "--bind", "0.0.0.0"]).bind == "0.0.0.0"


@pytest.mark.parametrize("flag", ["--mcap", "--rrd", "--summary"])
def test_an_output_never_overwrites_the_input(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder, flag: str
) -> None:
    s = make_stream(3)
    src = write_ros2(tmp_path / "in.mcap", s)
    before = src.read_bytes()
    link = tmp_path / "link.mcap"
    link.symlink_to(src)
    for target in (src, link):
        for force in ((), ("--force",)):
            capfd.readouterr()
            rc = main(["replay", str(src), flag, str(target), "--no-progress", *force])
            err = capfd.readouterr().err
            assert rc == 2 and "is the input file" in err and "Traceback" not in err
            assert src.read_bytes() == before
    fault_log.tried_only()


def test_recover_never_overwrites_its_input(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    s = make_stream(3)
    src = write_ros2(tmp_path / "in.mcap", s)
    before = src.read_bytes()
    link = tmp_path / "link.mcap"
    link.symlink_to(src)
    hard = tmp_path / "hard.mcap"
    hard.hardlink_to(src)
    for target in (src, link, hard):
        capfd.readouterr()
        rc = main(["recover", str(src), str(target), "--force"])
        err = capfd.readouterr().err
        assert rc == 2 and "is the input file" in err and "Traceback" not in err
        assert src.read_bytes() == before
    # an existing output needs --force
    other = tmp_path / "other.mcap"
    other.write_bytes(b"keep")
    assert main(["recover", str(src), str(other)]) == 2 and other.read_bytes() == b"keep"
    res_ok = main(["recover", str(src), str(other), "--force"])
    assert res_ok == 0 and other.read_bytes()[:8] == b"\x89MCAP0\r\n"
    fault_log.tried_only()


def test_replay_of_a_file_that_is_not_an_mcap(
    tmp_path: Path, capfd: Cap, monkeypatch: Patch, fault_log: FaultRecorder
) -> None:
    for name, data in (("junk.mcap", b"not an mcap at all"), ("empty.mcap", b"")):
        path = tmp_path / name
        path.write_bytes(data)
        res = replay(tmp_path, path, capfd, monkeypatch)
        assert_clean_exit(res, 2)
        assert "not an MCAP file" in res.err and res.err.count("\n") == 1
        capfd.readouterr()
        assert main(["recover", str(path), str(tmp_path / f"fixed_{name}")]) == 2
        err = capfd.readouterr().err
        assert "neither an MCAP nor a Rerun" in err and err.count("\n") == 1
    fault_log.tried_only(2)
