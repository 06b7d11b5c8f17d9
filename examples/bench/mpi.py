"""Time per LB step of a fluid split over MPI ranks (mpi4py) against one process (make bench-mpi).

Interleaved rounds, best of each: one process with 1 and with `ranks` threads, `ranks` processes
of 1 thread (Fluid(comm=...), the lattice cut along z; the exchange overlapped with the interior
update, and, to compare, after the step: FLUCTLB_OVERLAP=0), and one process stepping one rank's
block alone (no exchange): the split run's time beyond that block's is the cost of the split
(messages, waiting, packing the layers, the ranks sharing memory bandwidth). Of that, the time
inside the transport's calls (Fluid.transport_stats: messages and waiting for the other rank).

    python examples/bench/mpi.py --size 64 --ranks 2 --steps 30 --rounds 3
"""

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path


def measure(shape, steps, threads, split):
    import fluctlb

    comm = None
    if split:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
    f = fluctlb.Fluid(shape, comm=comm, kT=1e-4, seed=1, threads=threads)
    f.step(3)
    if comm is not None:
        comm.Barrier()
    s0 = f.transport_stats() or {"seconds": 0.0, "bytes_sent": 0}
    t = time.perf_counter()
    f.step(steps)
    if comm is not None:
        comm.Barrier()
    dt = (time.perf_counter() - t) / steps
    s1 = f.transport_stats() or {"seconds": 0.0, "bytes_sent": 0}
    wait = (s1["seconds"] - s0["seconds"]) / steps
    sent = (s1["bytes_sent"] - s0["bytes_sent"]) / steps
    if comm is None or comm.rank == 0:
        print(f"{dt:.6e} {wait:.6e} {sent:.0f}")


def run(cmd, overlap=True):
    """(seconds per step, seconds per step in the transport, bytes sent per step); with
    `overlap` False the split fluid exchanges after its step (FLUCTLB_OVERLAP=0)."""
    # numpy's BLAS threads would compete with the ranks for the cores.
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    env["FLUCTLB_OVERLAP"] = "1" if overlap else "0"
    out = subprocess.run(
        cmd, check=True, capture_output=True, text=True, env=env
    ).stdout
    return tuple(float(x) for x in out.split()[-3:])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--measure", nargs=3, help=argparse.SUPPRESS)
    a = ap.parse_args()
    n, k = a.size, a.ranks
    if a.measure:
        threads, split, block = map(int, a.measure)
        shape = (n, n, n // k if block else n)
        measure(shape, a.steps, threads, bool(split))
        return
    me = [sys.executable, __file__, "--size", str(n), "--ranks", str(k)]
    me += ["--steps", str(a.steps)]
    mpiexec = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(k)]
    split_name, alone_name = f"{k} ranks x 1 thread", f"one rank's block alone (1/{k})"
    after_name = f"{k} ranks, exchange after the step"
    threads_name = f"1 process x {k} threads"
    split_cmd = [*mpiexec, *me, "--measure", "1", "1", "0"]
    modes = {
        "1 process x 1 thread": ([*me, "--measure", "1", "0", "0"], True),
        threads_name: ([*me, "--measure", str(k), "0", "0"], True),
        split_name: (split_cmd, True),
        after_name: (split_cmd, False),
        alone_name: ([*me, "--measure", "1", "0", "1"], True),
    }
    best = {m: (float("inf"), 0.0, 0.0) for m in modes}
    for _ in range(a.rounds):
        for m, (cmd, overlap) in modes.items():
            best[m] = min(best[m], run(cmd, overlap))
    print(f"{n}^3, noise, best of {a.rounds} interleaved rounds of {a.steps} steps")
    for m, (t, _, _) in best.items():
        print(f"  {m:32s} {t * 1e3:8.2f} ms/step  {n**3 / t / 1e6:7.1f} MLUPS")
    split, wait, sent = best[split_name]
    alone = best[alone_name][0]
    print(f"  split - block alone: {(split - alone) * 1e3:.2f} ms/step")
    print(
        f"  in the transport's calls (rank 0): {wait * 1e3:.2f} ms/step "
        f"({100 * wait / split:.1f} % of the step), {sent / 1e3:.0f} kB sent/step"
    )
    speed = best[threads_name][0] / split
    print(f"  speed of {split_name} / {threads_name}: {speed:.3f}")
    after, after_wait, _ = best[after_name]
    print(
        f"  overlapped / exchange after the step: {split / after:.3f} in time per step; "
        f"in the transport's calls {wait * 1e3:.2f} / {after_wait * 1e3:.2f} ms"
    )


if __name__ == "__main__":
    main()
