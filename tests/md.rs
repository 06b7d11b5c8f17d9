//! The native MD: Langevin solvent (no hydrodynamics), a bead–spring polymer in the LB fluid.

use fluctlb::analysis::{block_mean_stderr, linear_fit};
use fluctlb::md::forces::{BondKind, PairPotential};
use fluctlb::md::observables::msd;
use fluctlb::{CouplingParams, Fluid, FluidParams, System};

/// Free particles under Langevin friction: m⟨v²⟩ = kT (full-step velocities, exact for this
/// scheme) and D = kT/Γ from the MSD slope. 2000 particles, the MSD from t = 100 to 400 (m/Γ =
/// 1): the relative standard error of D is about √(2/(3·2000)) ≈ 2 %; tolerance 4 SE from 8
/// groups.
#[test]
fn langevin_temperature_and_diffusion() {
    let (kt, g, m) = (1.5, 2.0, 2.0);
    let mut s = System::langevin([20.0; 3], 0.05, g, kt, 4).unwrap();
    for i in 0..2000u64 {
        let w = |j| {
            fluctlb::rng::open01(fluctlb::rng::block(9, fluctlb::rng::Stream::Particle, 1, i, j)[0])
                * 20.0
        };
        s.add_particle(0, m, [w(0), w(1), w(2)], [0.0; 3]).unwrap();
    }
    s.run(2000).unwrap(); // 100 time units
    let start = s.unwrapped.clone();
    let (mut t, mut kts, mut groups) = (Vec::new(), Vec::new(), vec![Vec::new(); 8]);
    for k in 1..=60 {
        s.run(100).unwrap();
        t.push(k as f64 * 5.0);
        kts.push(s.particle_temperature());
        for (gi, gm) in groups.iter_mut().enumerate() {
            let r = gi * 250..(gi + 1) * 250;
            gm.push(msd(&start[r.clone()], &s.unwrapped[r]));
        }
    }
    let (mt, st) = block_mean_stderr(&kts, 10);
    println!("Langevin kT = {mt:.4} ± {st:.4} (input {kt})");
    assert!((mt - kt).abs() < 4.0 * st && st < 0.01 * kt);
    let ds: Vec<f64> = groups.iter().map(|gm| linear_fit(&t, gm).1 / 6.0).collect();
    let d = ds.iter().sum::<f64>() / 8.0;
    let se = (ds.iter().map(|x| (x - d).powi(2)).sum::<f64>() / 56.0).sqrt();
    println!("Langevin D = {d:.4} ± {se:.4} (kT/Gamma = {})", kt / g);
    assert!((d - kt / g).abs() < 4.0 * se && se < 0.05 * kt / g);
}

/// A Kremer–Grest chain (FENE k = 30, R0 = 1.5, WCA ε = σ = 1) of 16 beads in the LB fluid at
/// kT = 1 (lattice units a = 1, τ = 0.01 = Δt, lattice ν = 1/6, Γ = 5 so Γτ/ρa³ = 0.05): runs
/// stably, conserves the total momentum, and its beads have m⟨v²⟩ = kT within 4 SE.
#[test]
fn kremer_grest_chain_in_lb_is_stable_at_kt() {
    let tau = 0.01;
    let fl = Fluid::new(FluidParams {
        shape: [12, 12, 12],
        agrid: 1.0,
        tau,
        density: 1.0,
        viscosity: 1.0 / 6.0 / tau,
        kt: 1.0,
        seed: 3,
        ..Default::default()
    })
    .unwrap();
    let mut s = System::new(
        fl,
        CouplingParams {
            friction: 5.0,
            dt: tau,
            seed: 4,
            ..Default::default()
        },
    )
    .unwrap();
    for i in 0..16 {
        s.add_particle(
            0,
            1.0,
            [
                3.0 + 0.97 * i as f64 * 0.5,
                6.0 + 0.84 * (i % 2) as f64,
                6.0,
            ],
            [0.0; 3],
        )
        .unwrap();
    }
    for i in 1..16 {
        s.add_bond(i - 1, i, BondKind::Fene { k: 30.0, r0: 1.5 })
            .unwrap();
    }
    s.set_pair(PairPotential::wca(1.0, 1.0)).unwrap();
    s.run(2000).unwrap();
    let p0 = s.total_momentum();
    let mut kts = Vec::new();
    for _ in 0..400 {
        s.run(20).unwrap();
        kts.push(s.particle_temperature());
    }
    let p = s.total_momentum();
    for a in 0..3 {
        assert!(
            (p[a] - p0[a]).abs() < 1e-10,
            "momentum {a}: {:e}",
            p[a] - p0[a]
        );
    }
    let (m, se) = block_mean_stderr(&kts, 20);
    println!("polymer bead kT = {m:.4} ± {se:.4}");
    assert!((m - 1.0).abs() < 4.0 * se && se < 0.03, "{m} ± {se}");
}

/// A system that does not own its fluid (`System::coupled`, as the Python `System` uses it)
/// runs bitwise as one that does (`System::new`), also with a wall, over an LB step boundary
/// (τ/Δt = 2); each kind refuses the other's calls, and the wrong fluid is refused by name.
#[test]
fn coupled_system_runs_as_the_owning_one() {
    let params = FluidParams {
        shape: [8, 6, 7],
        kt: 1e-3,
        seed: 11,
        ..Default::default()
    };
    let make_fluid = || {
        let mut f = Fluid::new(params.clone()).unwrap();
        f.add_wall(fluctlb::Face::ZLo, [0.0; 3]).unwrap();
        f
    };
    let cp = CouplingParams {
        friction: 0.5,
        dt: 0.5,
        seed: 2,
        ..Default::default()
    };
    let add = |s: &mut System| {
        for k in 0..20 {
            let r = [
                0.37 * k as f64 % 8.0,
                0.61 * k as f64 % 6.0,
                0.5 + 0.29 * k as f64,
            ];
            s.add_particle(0, 2.0, r, [0.01, -0.02, 0.0]).unwrap();
        }
    };
    let mut owning = System::new(make_fluid(), cp.clone()).unwrap();
    add(&mut owning);
    owning.run(9).unwrap();
    let mut fluid = make_fluid();
    let mut coupled = System::coupled(&fluid, cp).unwrap();
    add(&mut coupled);
    coupled.run_in(&mut fluid, 4).unwrap();
    for _ in 0..5 {
        coupled.step_in(&mut fluid).unwrap();
    }
    let bits = |v: &[[f64; 3]]| -> Vec<u64> { v.iter().flatten().map(|x| x.to_bits()).collect() };
    assert_eq!(bits(&owning.positions), bits(&coupled.positions));
    assert_eq!(bits(&owning.velocities), bits(&coupled.velocities));
    let own_fluid = owning.fluid().unwrap();
    assert_eq!(own_fluid.steps_done(), fluid.steps_done());
    assert_eq!(
        own_fluid.populations_at(3, 2, 0).map(f64::to_bits),
        fluid.populations_at(3, 2, 0).map(f64::to_bits)
    );
    assert_eq!(
        owning.total_momentum().map(f64::to_bits),
        coupled.total_momentum_in(&fluid).unwrap().map(f64::to_bits)
    );
    let e = coupled.step().unwrap_err().to_string();
    assert!(e.contains("call step_in(fluid"), "{e}");
    let e = owning.step_in(&mut fluid).unwrap_err().to_string();
    assert!(e.contains("keeps its own fluid"), "{e}");
    let mut other = Fluid::new(FluidParams { seed: 12, ..params }).unwrap();
    let e = coupled.step_in(&mut other).unwrap_err().to_string();
    assert!(
        e.contains("must be the fluid the system was made for"),
        "{e}"
    );
    let mut lv = System::langevin([5.0; 3], 0.1, 1.0, 1.0, 1).unwrap();
    let e = lv.step_in(&mut fluid).unwrap_err().to_string();
    assert!(e.contains("has no fluid"), "{e}");
}
