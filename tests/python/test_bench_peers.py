"""make bench-peers reads the table `fluctlb bench` prints: keep the two in step."""

import importlib.util
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_peers_script_parses_fluctlb_bench():
    spec = importlib.util.spec_from_file_location(
        "peers", ROOT / "examples/bench/peers.py"
    )
    peers = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(peers)  # lbmpy is imported only when the benchmark runs
    cmd = [
        str(ROOT / "target/release/fluctlb"),
        "bench",
        "--size",
        "8",
        "--threads",
        "1",
    ]
    cmd += ["--seconds", "0.03", "--copy-mib", "8"]
    for k in peers.FLUCTLB_KERNELS:
        cmd += ["--kernel", k]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    mlups, bw = peers.parse_fluctlb(out)
    assert set(mlups) == {(8, 1, name) for name in peers.FLUCTLB_KERNELS.values()}
    assert all(m > 0 for m in mlups.values()) and bw > 0


def test_peers_script_reads_the_f32_rows():
    spec = importlib.util.spec_from_file_location(
        "peers", ROOT / "examples/bench/peers.py"
    )
    peers = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(peers)
    cmd = [str(ROOT / "target/release/fluctlb"), "bench", "--size", "8"]
    cmd += ["--threads", "1", "--seconds", "0.03", "--copy-mib", "8"]
    cmd += ["--precision", "f64", "--precision", "f32"]
    for k in peers.FLUCTLB_KERNELS:
        cmd += ["--kernel", k]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    mlups, _ = peers.parse_fluctlb(out)
    want = {
        (8, 1, name + suffix)
        for name in peers.FLUCTLB_KERNELS.values()
        for suffix in peers.SUFFIX.values()
    }
    assert set(mlups) == want
    assert "bytes moved per node update: 152 (19 f32 read + 19 written)" in out
