"""Time per LB step of a fluid split over MPI ranks (mpi4py) against one process (make bench-mpi).

Interleaved rounds, best of each: one process with 1 and with `ranks` threads, `ranks` processes
of 1 thread (Fluid(comm=...), the lattice cut along z), and one process stepping one rank's
block alone (no exchange): the split run's time beyond that block's is the cost of the exchange
(messages, waiting, and the sharing of memory bandwidth between the ranks).

    python examples/bench/mpi.py --size 64 --ranks 2 --steps 30 --rounds 3
"""

import argparse
import subprocess
import sys
import time
from pathlib import Path


def measure(size, shape, steps, threads, split):
    import fluctlb

    comm = None
    if split:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
    f = fluctlb.Fluid(shape, comm=comm, kT=1e-4, seed=1, threads=threads)
    f.step(3)
    if comm is not None:
        comm.Barrier()
    t = time.perf_counter()
    f.step(steps)
    if comm is not None:
        comm.Barrier()
    dt = (time.perf_counter() - t) / steps
    if comm is None or comm.rank == 0:
        print(f"{dt:.6e}")


def run(cmd):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return float(out.split()[-1])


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
        measure(n, shape, a.steps, threads, bool(split))
        return
    me = [
        sys.executable,
        __file__,
        "--size",
        str(n),
        "--ranks",
        str(k),
        "--steps",
        str(a.steps),
    ]
    mpiexec = str(Path(sys.executable).parent / "mpiexec")
    modes = {
        "1 process x 1 thread": me + ["--measure", "1", "0", "0"],
        f"1 process x {k} threads": me + ["--measure", str(k), "0", "0"],
        f"{k} ranks x 1 thread": [mpiexec, "-n", str(k)]
        + me
        + ["--measure", "1", "1", "0"],
        f"one rank's block alone (1/{k}, 1 thread)": me + ["--measure", "1", "0", "1"],
    }
    best = {m: float("inf") for m in modes}
    for _ in range(a.rounds):
        for m, cmd in modes.items():
            best[m] = min(best[m], run(cmd))
    nodes = n**3
    print(f"{n}^3, noise, best of {a.rounds} interleaved rounds of {a.steps} steps")
    for m, t in best.items():
        print(f"  {m:40s} {t * 1e3:8.2f} ms/step  {nodes / t / 1e6:7.1f} MLUPS")
    split, alone = (
        best[f"{k} ranks x 1 thread"],
        best[f"one rank's block alone (1/{k}, 1 thread)"],
    )
    face = 5 * n * n * 8  # the five crossing directions of one face, f64
    print(f"  exchange per step (split - block alone): {(split - alone) * 1e3:.2f} ms")
    print(f"  bytes sent per rank per step: {2 * face} (two faces of 5 x {n}^2 f64)")
    print(
        f"  ratio {k} ranks x 1 thread / 1 x {k} threads (speed): "
        f"{best[f'1 process x {k} threads'] / split:.3f}"
    )


if __name__ == "__main__":
    main()
