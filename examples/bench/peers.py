"""fluctlb against lbmpy's generated D3Q19 kernels, timed in the same run (make bench-peers).

lbmpy 2.0 / pystencils 2.0 generate the kernels a user of ESPResSo 4.3 already has: SRT,
weighted-orthogonal MRT (shear, bulk, even, odd rates) and fluctuating MRT (Philox noise on
every non-conserved moment), f64 and f32, fused pull stream-collide between two grids with a
one-node ghost layer, OpenMP, the widest x86 vector target the CPU has, the compiler flags of
pystencils (-Ofast -march=native). The timed loop calls only the kernel: no ghost-layer copies
(which a periodic lbmpy run adds), so these are the kernels' best figures.

Fair timing: per (size, threads) point, three rounds of `fluctlb bench` (all its kernels) then
every lbmpy kernel (A B A B A B); fluctlb bench reports the best of three segments of
seconds/3, so each lbmpy figure is too, and each row shows the best of the three rounds.
Before timing, the fluctuating kernels are checked for <u_a^2> = kT/rho (equipartition).

Needs the packages of examples/bench/requirements-peers.txt; runs offline.
"""

import argparse
import ctypes
import os
import re
import subprocess
import sys
import time

import numpy as np

Q = 19
KT = 1e-4
SEED = 42  # compile-time: pystencils 2.0 does not compile a symbolic Philox seed
RATES = {
    "omega": 1.6,
    "omega_shear": 1.6,
    "omega_bulk": 1.2,
    "omega_even": 1.0,
    "omega_odd": 1.0,
}
LBMPY_KERNELS = ["srt", "mrt", "fluct"]
FLUCTLB_KERNELS = {
    "deterministic": "deterministic",
    "uniform": "fluct-uniform",
    "gaussian": "fluct-gaussian",
}
# (fluctlb kernel, lbmpy kernel) per row, in f64 and in f32 (fluctlb `--precision f32` rows carry
# the kernel name with "-f32" appended: f32 storage of n_i - w_i rho, f64 arithmetic).
ROWS = [
    ("deterministic", "mrt"),
    ("deterministic", "srt"),
    ("uniform", "fluct"),
    ("gaussian", "fluct"),
]


def parse_fluctlb(text):
    """({(size, threads, kernel name): MLUPS}, best copy GB/s) from `fluctlb bench`."""
    rows = re.findall(r"^\s*(\d+)\^3\s+(\d+)\s+(\S+)\s+([\d.]+)", text, re.MULTILINE)
    bw = re.findall(
        r"^copy bandwidth, \d+ thread\(s\): ([\d.]+) GB/s", text, re.MULTILINE
    )
    mlups = {(int(s), int(t), k): float(m) for s, t, k, m in rows}
    return mlups, max(float(b) for b in bw)


SUFFIX = {"float64": "", "float32": "-f32"}


def fluctlb_bench(binary, n, threads, seconds):
    """({(kernel, dtype): MLUPS}, copy GB/s) of one `fluctlb bench` run, f64 and f32."""
    cmd = [binary, "bench", "--size", str(n), "--threads", str(threads)]
    cmd += ["--seconds", str(seconds), "--precision", "f64", "--precision", "f32"]
    for k in FLUCTLB_KERNELS:
        cmd += ["--kernel", k]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    res, bw = parse_fluctlb(out)
    return {
        (k, d): res[(n, threads, FLUCTLB_KERNELS[k] + SUFFIX[d])]
        for k in FLUCTLB_KERNELS
        for d in SUFFIX
    }, bw


class OtherLoad:
    """CPU cores other processes kept busy (from /proc/stat) while we measured."""

    def __init__(self):
        self.t0, self.busy0, self.own0 = time.perf_counter(), self._busy(), self._own()

    @staticmethod
    def _busy():
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:8]]
        return (v[0] + v[1] + v[2] + v[5] + v[6]) / os.sysconf("SC_CLK_TCK")

    @staticmethod
    def _own():
        t = os.times()
        return t.user + t.system + t.children_user + t.children_system

    def cores(self):
        dt = time.perf_counter() - self.t0
        return max(0.0, (self._busy() - self.busy0) - (self._own() - self.own0)) / dt


def rates(group):
    """ESPResSo's 4 MRT rates per moment group (module level: lbmpy hashes it)."""
    import sympy as sp
    from lbmpy.moments import get_order, is_bulk_moment, is_shear_moment

    order = get_order(group[0])
    if order < 2:
        return [0] * len(group)
    if any(is_bulk_moment(m, 3) for m in group):
        name = "omega_bulk"
    elif any(is_shear_moment(m, 3) for m in group):
        name = "omega_shear"
    else:
        name = "omega_even" if order % 2 == 0 else "omega_odd"
    return [sp.Symbol(name)] * len(group)


def build_kernels(dtypes, cache):
    """{(kernel, dtype): compiled function} and the stencil."""
    import pystencils as ps
    import sympy as sp
    from lbmpy import LBMConfig, LBMOptimisation, LBStencil, Method, Stencil
    from lbmpy.creationfunctions import create_lb_update_rule
    from lbmpy.enums import CollisionSpace
    from lbmpy.methods.creationfunctions import CollisionSpaceInfo
    from pystencils.jit import CpuJit
    from pystencils.jit.cpu.compiler_info import CompilerInfo
    from pystencils.sympyextensions.random import Philox

    stencil = LBStencil(Stencil.D3Q19)
    targets = ps.Target.available_vector_cpu_targets()
    target = ps.Target.X86_AVX512 if ps.Target.X86_AVX512 in targets else targets[-1]

    compiler = CompilerInfo.get_default()
    print(f"  {target}, OpenMP, flags {' '.join(compiler.cxxflags())}", flush=True)
    jit = CpuJit(compiler_info=compiler, objcache=cache)
    opt = LBMOptimisation(cse_global=True, field_layout="fzyx")
    funcs = {}
    for dtype in dtypes:
        for kind in LBMPY_KERNELS:
            if kind == "srt":
                lc = LBMConfig(
                    stencil=stencil,
                    method=Method.SRT,
                    compressible=True,
                    relaxation_rate=sp.Symbol("omega"),
                    zero_centered=False,
                )
            else:
                kw = {}
                if kind == "fluct":
                    rng = Philox("fluctuation_rng", dtype, SEED)
                    kw["fluctuating"] = {"temperature": sp.Symbol("kT"), "rng": rng}
                space = CollisionSpaceInfo(CollisionSpace.POPULATIONS)
                lc = LBMConfig(
                    stencil=stencil,
                    method=Method.MRT,
                    weighted=True,
                    relaxation_rates=rates,
                    compressible=True,
                    zero_centered=False,
                    collision_space_info=space,
                    **kw,
                )
            cfg = ps.CreateKernelConfig(
                target=target, default_dtype=dtype, function_name=f"{kind}_{dtype}"
            )
            cfg.cpu.openmp.enable = True
            cfg.cpu.openmp.schedule = "static"
            cfg.cpu.vectorize.enable = True
            cfg.cpu.vectorize.assume_inner_stride_one = True
            cfg.ghost_layers = 1
            # SIMD Philox needs counters as wide as the floats
            cfg.index_dtype = "int64" if dtype == "float64" else "int32"
            t0 = time.perf_counter()
            rule = create_lb_update_rule(
                lbm_config=lc, lbm_optimisation=opt, config=cfg
            )
            fn = jit.compile(ps.create_kernel(rule, config=cfg))
            print(
                f"  generated and compiled {kind:5s} {dtype}: {time.perf_counter() - t0:.1f} s",
                flush=True,
            )
            funcs[(kind, dtype)] = fn
    return funcs, stencil


class Grids:
    """Two fzyx grids (x fastest) of n^3 nodes plus one ghost layer, at rest (rho = 1)."""

    def __init__(self, n, dtype, weights):
        shape = (Q, n + 2, n + 2, n + 2)
        self.a = [np.empty(shape, dtype).transpose(3, 2, 1, 0) for _ in range(2)]
        for g in self.a:
            g[...] = weights
        self.n, self.t = n, 0

    def step(self, fn, steps, kw, periodic=False):
        for _ in range(steps):
            src, dst = self.a[self.t & 1], self.a[1 - (self.t & 1)]
            if periodic:  # ghost layer = the opposite interior plane (edges follow)
                for ax in range(3):
                    lead = (slice(None),) * ax
                    src[lead + (0,)] = src[lead + (-2,)]
                    src[lead + (-1,)] = src[lead + (1,)]
            extra = {"time_step": self.t} if "kT" in kw else {}
            fn(src=src, dst=dst, **kw, **extra)
            self.t += 1

    def interior(self):
        return self.a[self.t & 1][1:-1, 1:-1, 1:-1]


def kernel_kw(kind):
    return {**RATES, "kT": KT} if kind == "fluct" else dict(RATES)


def best_segment(grids, fn, kw, seconds):
    """Best MLUPS of three segments of seconds/3 each (as `fluctlb bench`), after 2 steps."""
    grids.step(fn, 2, kw)
    best = 0.0
    for _ in range(3):
        steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds / 3:
            grids.step(fn, 1, kw)
            steps += 1
        best = max(best, grids.n**3 * steps / (time.perf_counter() - t0) / 1e6)
    return best


def check_thermal(fn, dtype, stencil, weights, n=16, equil=300, samples=200, every=5):
    """rho <u_a^2> / kT (equipartition: 1) per component on a periodic n^3 box.

    SE from 10 blocks in time (the samples are correlated); verdict |mean - 1| < 3 SE.
    """
    g = Grids(n, dtype, weights)
    kw = kernel_kw("fluct")
    g.step(fn, equil, kw, periodic=True)
    c = np.array(stencil, dtype=np.float64)
    vals = []
    for _ in range(samples):
        g.step(fn, every, kw, periodic=True)
        f = g.interior().astype(np.float64)
        rho = f.sum(-1)
        u = (f @ c) / rho[..., None]
        vals.append((rho[..., None] * u**2).mean(axis=(0, 1, 2)) / KT)
    vals = np.array(vals)  # samples x 3
    blocks = vals.reshape(10, -1, 3).mean(axis=1)
    mean, se = vals.mean(0), blocks.std(0, ddof=1) / np.sqrt(10)
    allm, alls = mean.mean(), blocks.mean(1).std(ddof=1) / np.sqrt(10)
    ok = abs(allm - 1) < 3 * alls
    comps = ", ".join(f"{a} {m:.4f}±{s:.4f}" for a, m, s in zip("xyz", mean, se))
    print(
        f"  lbmpy fluct {dtype}, {n}^3, {samples} samples every {every} steps: "
        f"rho<u_a^2>/kT = {comps}; all {allm:.4f}±{alls:.4f} (expected 1): "
        f"{'thermalised' if ok else 'NOT thermalised'} (|dev| {'<' if ok else '>='} 3 SE)"
    )
    return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fluctlb", default="target/release/fluctlb")
    ap.add_argument("--sizes", default="64,128")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--seconds", type=float, default=1.5, help="per measurement")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--cache", default="target/peers-jit", help="compiled-kernel cache")
    ap.add_argument("--quick", action="store_true", help="32^3, 1 thread, 0.5 s")
    args = ap.parse_args()
    if args.quick:
        args.sizes, args.threads, args.seconds = "32", "1", 0.5
    sizes = [int(s) for s in args.sizes.split(",")]
    threads = [int(t) for t in args.threads.split(",")]

    import lbmpy
    import pystencils as ps
    from lbmpy.maxwellian_equilibrium import get_weights

    print(f"lbmpy {lbmpy.__version__}, pystencils {ps.__version__}", flush=True)
    dtypes = ["float64", "float32"]
    funcs, stencil = build_kernels(dtypes, args.cache)
    weights = np.array([float(w) for w in get_weights(stencil)])
    checks = [check_thermal(funcs[("fluct", d)], d, stencil, weights) for d in dtypes]
    thermal = all(checks)
    gomp = ctypes.CDLL("libgomp.so.1")  # the OpenMP runtime the kernels run on

    head = (
        f"{'size':>5} {'thr':>3}  {'fluctlb':<18} {'MLUPS':>6}  {'lbmpy':<12} "
        f"{'MLUPS':>6} {'ratio':>6}"
    )
    table = []
    for n in sizes:
        grids = {d: Grids(n, d, weights) for d in dtypes}
        for t in threads:
            gomp.omp_set_num_threads(t)
            load = OtherLoad()
            fl = {(k, d): 0.0 for k in FLUCTLB_KERNELS for d in SUFFIX}
            lb = {key: 0.0 for key in funcs}
            bw = 0.0
            for _ in range(args.rounds):
                res, b = fluctlb_bench(args.fluctlb, n, t, args.seconds)
                fl = {k: max(fl[k], res[k]) for k in fl}
                bw = max(bw, b)
                for (kind, d), fn in funcs.items():
                    m = best_segment(grids[d], fn, kernel_kw(kind), args.seconds)
                    lb[(kind, d)] = max(lb[(kind, d)], m)
            rows = [
                (
                    fk,
                    FLUCTLB_KERNELS[fk] + SUFFIX[d],
                    fl[(fk, d)],
                    f"{lk} {d.replace('float', 'f')}",
                    lb[(lk, d)],
                )
                for d in dtypes
                for fk, lk in ROWS
            ]
            for _, fname, fm, lname, lm in rows:
                ratio = f"{fm / lm:6.2f}" if fm is not None else "   n/a"
                fms = f"{fm:6.1f}" if fm is not None else "     -"
                table.append(
                    f"{n:>4}^3 {t:>3}  {fname:<18} {fms}  {lname:<12} {lm:6.1f} {ratio}"
                )
            table.append(
                f"{'':>9}  (copy bandwidth {bw:.1f} GB/s = {bw * 1e3 / 304:.1f} MLUPS "
                f"at 304 B/node, twice that at 152 B/node in f32; other processes used "
                f"{load.cores():.2f} cores)"
            )
            print("\n".join([head] + table[-len(rows) - 1 :]), flush=True)
    print(
        f"\nbest of {args.rounds} interleaved rounds, {args.seconds} s per measurement; "
        f"ratio = fluctlb / lbmpy; lbmpy fluctuating kernels "
        f"{'thermalised' if thermal else 'NOT thermalised'}"
    )
    if len(sizes) * len(threads) > 1:
        print("\n".join([head] + table))
    return 0 if thermal else 1


if __name__ == "__main__":
    sys.exit(main())
