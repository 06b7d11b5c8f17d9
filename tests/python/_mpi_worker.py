"""The MPI side of tests/python/test_mpi.py, run by `mpiexec -n K python _mpi_worker.py CASE OUT`.

`fluid`: the fluid of `setup` on every decomposition of DECOMPOSITIONS[K] (and the default one);
rank 0 writes the gathered populations and totals to OUT/fluid.npz. `coupling`: Fluid + Coupling
with each rank holding a share of the particles; rank 0 writes the forces by id. `failures`: bad
input on one rank and an instability inside one block; every rank writes the messages it got to
OUT/failures.<rank>.json. `save`, `load`: a collective checkpoint written on some rank count and
read on another. Not collected by pytest (no test_ prefix).
"""

import json
import sys
from pathlib import Path

import fluctlb
import numpy as np
from mpi4py import MPI

SHAPE = (12, 10, 9)
STEPS = 200
KW = {
    "viscosity": 0.13,
    "kT": 1e-4,
    "seed": 17,
    "force_density": (2e-5, -1e-5, 0.0),
    "ghost_modes": "trt",
    "threads": 1,
}
# Even and uneven cuts (10 over 4, 9 over 2, 12 over 3), x, y and z split, per rank count.
DECOMPOSITIONS = {
    1: [None],
    2: [None, (1, 2, 1), (1, 1, 2)],
    3: [None, (1, 3, 1), (1, 1, 3)],
    4: [None, (2, 2, 1), (1, 4, 1), (2, 1, 2)],
}


def solid():
    """A sphere of radius 2.6 nodes near the middle, cut by most decompositions' faces."""
    g = np.indices(SHAPE).astype(float)
    c = np.array([5.2, 4.6, 4.1]).reshape(3, 1, 1, 1)
    return ((g - c) ** 2).sum(axis=0) < 2.6**2


def initial(populations):
    """A shear wave: mass moved between directions 1 (+x) and 2 (-x), varying along y."""
    n = populations.copy()
    y = np.arange(SHAPE[1]).reshape(1, -1, 1)
    wave = 1e-3 * np.cos(2 * np.pi * y / SHAPE[1])
    n[..., 1] += wave
    n[..., 2] -= wave
    return n


def setup(comm=None, decomposition=None, whole_arrays=True):
    """The test fluid: walls on the z faces (one moving), a solid sphere, a shear wave.

    `whole_arrays`: pass the mask and the populations for the whole lattice (each rank takes
    its block), else only this rank's block.
    """
    f = fluctlb.Fluid(SHAPE, comm=comm, decomposition=decomposition, **KW)
    f.add_wall("zlo")
    f.add_wall("zhi", (0.02, 0.0, 0.0))
    mask = solid()
    n = initial(fluctlb.Fluid(SHAPE, **KW).populations)
    if not whole_arrays:
        o, s = f.local_offset, f.local_shape
        block = tuple(slice(o[a], o[a] + s[a]) for a in range(3))
        mask, n = mask[block], n[block]
    f.set_solid(np.ascontiguousarray(mask))
    f.populations = n
    return f


def fluid_case(comm, out):
    results = {}
    for k, d in enumerate(DECOMPOSITIONS[comm.size]):
        f = setup(comm, d, whole_arrays=k % 2 == 0)
        f.step(STEPS)
        pops = f.gather("populations")
        st = f.transport_stats()
        assert (
            st is None
            if comm.size == 1
            else st["calls"] > STEPS and st["bytes_sent"] > 0
        )
        totals = [f.total_mass(), *f.total_momentum(), f.kinetic_temperature()]
        # Every rank got the same totals, bit for bit.
        assert comm.allgather(totals) == [totals] * comm.size
        if comm.rank == 0:
            name = "x".join(map(str, f.decomposition))
            results[f"pops_{name}"] = pops
            results[f"totals_{name}"] = np.array(totals)
        else:
            assert pops is None
    if comm.rank == 0:
        np.savez(out / "fluid.npz", **results)


def particles():
    rng = np.random.default_rng(5)
    n = 60
    pos = rng.uniform(0, 1, (n, 3)) * np.array(SHAPE)
    vel = 0.05 * (rng.uniform(0, 1, (n, 3)) - 0.5)
    ids = 1000 + 7 * np.arange(n, dtype=np.uint64)
    return ids, pos, vel


def coupled_run(comm=None, lb_steps=40, k=2, dt=0.5, mass=3.0):
    """Fluid + Coupling, k MD steps per LB step; rank r holds the particles i = r mod ranks."""
    f = setup(comm)
    c = fluctlb.Coupling(f, friction=0.4, dt=dt, seed=5)
    ids, pos, vel = particles()
    if comm is not None:
        mine = np.arange(len(ids)) % comm.size == comm.rank
        ids, pos, vel = ids[mine], pos[mine].copy(), vel[mine].copy()
    for _ in range(lb_steps * k):
        forces = c.forces(pos, vel, ids=ids)
        # Euler steps, reflected at the z walls; x and y wrap through the periodic faces.
        vel += forces * dt / mass
        pos += vel * dt
        out = (pos[:, 2] < 0) | (pos[:, 2] > SHAPE[2])
        pos[:, 2] = np.clip(pos[:, 2], 0, SHAPE[2])
        vel[out, 2] *= -1
        pos[:, :2] %= np.array(SHAPE[:2])
        c.end_step()
    return ids, forces, f


def coupling_case(comm, out):
    ids, forces, f = coupled_run(comm)
    got = comm.gather((ids, forces), root=0)
    pops = f.gather("populations")
    if comm.rank == 0:
        i = np.concatenate([g[0] for g in got])
        fo = np.concatenate([g[1] for g in got])
        order = np.argsort(i)
        np.savez(out / "coupling.npz", ids=i[order], forces=fo[order], pops=pops)


def failure(call):
    """The error `call` raised: its class and message (None if it did not raise)."""
    try:
        call()
    except fluctlb.FluctlbError as e:
        return [type(e).__name__, str(e)]
    return None


def failures_case(comm, out):
    r = comm.rank
    f = fluctlb.Fluid(SHAPE, comm=comm, **KW)
    got = {}
    # Bad input on one rank only: every rank reports that rank's error, none hangs.
    bad_mask = np.zeros((3, 3, 3) if r == 1 else SHAPE, dtype=bool)
    got["mask"] = failure(lambda: f.set_solid(bad_mask))
    got["wall"] = failure(lambda: f.add_wall("xhi" if r != 2 else "top"))
    got["gather"] = failure(lambda: f.gather("velocity" if r != 0 else "speed"))
    # A decomposition that does not fit the ranks, and shapes that differ between ranks.
    got["decomposition"] = failure(
        lambda: fluctlb.Fluid(SHAPE, comm=comm, decomposition=(2, 2, 2))
    )
    got["shape"] = failure(lambda: fluctlb.Fluid((12, 10, 9 + r), comm=comm))
    got["system"] = failure(lambda: fluctlb.System(f, dt=1.0, friction=1.0))
    # Still in step after all that: a collective call works.
    f.step(2)
    # One supersonic node inside one rank's block: every rank stops at the same step with the
    # message of the undivided run.
    u = fluctlb.Fluid(SHAPE, comm=comm, threads=1)
    n = u.gather("populations")
    if r == 0:
        w = fluctlb.Fluid(SHAPE, threads=1)
        hot = w.populations.copy()
        # rho = 1, u_x = 0.9 at (9, 7, 2): all of the mass moving along +x.
        hot[9, 7, 2] = 0.0
        hot[9, 7, 2, 1] = 0.9
        hot[9, 7, 2, 0] = 0.1
        n = hot
        w.populations = hot
        got["unstable_whole"] = failure(lambda: w.step(5))
    u.populations = comm.bcast(n, root=0)
    got["unstable"] = failure(lambda: u.step(5))
    got["steps_done"] = u.steps_done
    (out / f"failures.{r}.json").write_text(json.dumps(got))


# Steps before a checkpoint and after it (`save` then `load` cases).
SAVE_AT, MORE = 60, 40


def save_case(comm, out):
    """Run SAVE_AT steps and save collectively to OUT/split.ckpt."""
    f = setup(comm)
    f.step(SAVE_AT)
    f.save(out / "split.ckpt")


def load_case(comm, out):
    """Load OUT/split.ckpt (saved on another rank count) into the fluid of `setup`, whose
    initial populations differ from the saved ones, and run MORE steps."""
    f = setup(comm)
    f.load(out / "split.ckpt")
    steps = f.steps_done
    f.step(MORE)
    pops = f.gather("populations")
    if comm.rank == 0:
        np.savez(out / f"loaded{comm.size}.npz", pops=pops, steps=steps)


if __name__ == "__main__":
    case, out = sys.argv[1], Path(sys.argv[2])
    cases = {
        "fluid": fluid_case,
        "coupling": coupling_case,
        "failures": failures_case,
        "save": save_case,
        "load": load_case,
    }
    cases[case](MPI.COMM_WORLD, out)
