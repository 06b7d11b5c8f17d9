//! The compiled kernel variants (portable, AVX2+FMA, AVX-512; chosen at run time, forced by
//! `Fluid::set_kernel` or `FLUCTLB_KERNEL`) give bitwise the same fluid.

mod common;

use fluctlb::fluid::simd::KernelVariant;
use fluctlb::rng::NoiseKind;
use fluctlb::Precision;

/// Populations of every node after `steps` steps of the busy fluid of `common` (noise, a body
/// force, node forces, a moving wall and solid nodes), run with kernel `k`.
fn run(k: KernelVariant, noise: NoiseKind, kt: f64, steps: u64) -> Vec<u64> {
    let f = common::busy_fluid(Precision::F64, (noise, kt), k, 0, steps);
    let [nx, ny, nz] = f.shape();
    let mut out = Vec::new();
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                out.extend(f.populations_at(x, y, z).map(f64::to_bits));
            }
        }
    }
    out
}

#[test]
fn all_available_variants_are_bitwise_equal_to_portable() {
    let avail: Vec<_> = KernelVariant::ALL
        .into_iter()
        .filter(|k| k.available())
        .collect();
    eprintln!("variants on this CPU: {avail:?}");
    for (noise, kt) in [
        (NoiseKind::Gaussian, 1e-4),
        (NoiseKind::Uniform, 1e-4),
        (NoiseKind::Uniform, 0.0),
    ] {
        let want = run(KernelVariant::Portable, noise, kt, 12);
        for &k in &avail[1..] {
            let got = run(k, noise, kt, 12);
            let diff = want.iter().zip(&got).filter(|(a, b)| a != b).count();
            assert_eq!(
                diff, 0,
                "{k:?} vs portable ({noise:?}, kT {kt}): {diff} values differ"
            );
        }
    }
}

#[test]
fn unknown_or_unavailable_variant_is_refused_by_name() {
    let e = KernelVariant::parse("sse9", "FLUCTLB_KERNEL")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("FLUCTLB_KERNEL") && e.contains("sse9") && e.contains("portable"),
        "{e}"
    );
    for k in KernelVariant::ALL {
        assert_eq!(KernelVariant::parse(k.name(), "k").is_ok(), k.available());
    }
    assert!(KernelVariant::best().available());
}

fn bench_with_env(v: &str) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_fluctlb"))
        .args([
            "bench",
            "--size",
            "8",
            "--threads",
            "1",
            "--kernel",
            "deterministic",
        ])
        .args(["--seconds", "0.05", "--copy-mib", "8"])
        .env("FLUCTLB_KERNEL", v)
        .output()
        .unwrap()
}

#[test]
fn bench_prints_the_variant_and_the_env_var_forces_it() {
    let out = bench_with_env("portable");
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{s}");
    assert!(s.contains("kernel variant: portable"), "{s}");
    let out = bench_with_env("avx1024");
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(e.contains("FLUCTLB_KERNEL") && e.contains("avx1024"), "{e}");
}
