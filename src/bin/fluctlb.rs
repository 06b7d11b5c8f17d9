//! `fluctlb`: run a TOML configuration, or benchmark the kernel.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use fluctlb::analysis;
use fluctlb::bench::{self, Kernel, BYTES_PER_NODE};
use fluctlb::io::{config::Config, npy};
use fluctlb::lattice::memory;
use fluctlb::md::observables::{self as md_obs, Correlator};
use fluctlb::{Error, Fluid, NoiseKind, Precision, Result};

#[derive(Parser)]
#[command(
    name = "fluctlb",
    version,
    about = "Fluctuating lattice Boltzmann solvent"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a TOML configuration; writes observables.csv and .npy fields into --out. Ctrl-C
    /// stops at the next step, writes the final fields and exits with status 130.
    Run {
        config: PathBuf,
        #[arg(long, default_value = "out")]
        out: PathBuf,
        /// Threads (overrides run.threads; 0 = all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Print MLUPS and bytes moved per node update, with the copy-bandwidth bound.
    Bench {
        /// Cubic lattice edges.
        #[arg(long = "size", default_values_t = vec![32, 64, 128])]
        sizes: Vec<usize>,
        /// Thread counts (each >= 1).
        #[arg(long = "threads", default_values_t = vec![1, 2])]
        threads: Vec<usize>,
        /// Kernels: deterministic, uniform, gaussian.
        #[arg(long = "kernel", default_values_t = vec!["deterministic".to_string(), "uniform".to_string(), "gaussian".to_string()])]
        kernels: Vec<String>,
        /// Storage precisions of the populations: f64, f32 (f32 rows carry the kernel name
        /// with "-f32" appended; `--precision f64 --precision f32` times both).
        #[arg(long = "precision", default_values_t = vec!["f64".to_string()])]
        precisions: Vec<String>,
        /// Seconds per measurement.
        #[arg(long, default_value_t = 1.5)]
        seconds: f64,
        /// Size of each copy buffer in MiB (must exceed the last-level cache).
        #[arg(long, default_value_t = 1024)]
        copy_mib: usize,
        /// Also time the particle coupling with this many particles in a 32³ fluid (0 = skip).
        #[arg(long, default_value_t = 0)]
        particles: usize,
    },
    /// Measure the effective friction of a point particle, g of 1/Γ_eff = 1/Γ + 1/(g η a)
    /// averaged over positions in the lattice cell, with its range (MD units throughout).
    Friction {
        /// Bare friction Γ.
        #[arg(long)]
        friction: f64,
        #[arg(long, default_value_t = 1.0)]
        agrid: f64,
        #[arg(long, default_value_t = 1.0)]
        tau: f64,
        #[arg(long, default_value_t = 1.0)]
        density: f64,
        /// Dynamic viscosity η.
        #[arg(long, default_value_t = 1.0 / 6.0)]
        viscosity: f64,
        /// MD time step (default: tau).
        #[arg(long)]
        dt: Option<f64>,
        /// zero or trt.
        #[arg(long, default_value = "zero")]
        ghost_modes: String,
        /// Also give Γ_eff in a periodic box of this edge (MD length).
        #[arg(long)]
        box_l: Option<f64>,
    },
}

/// SIGINT stops a run at the next step boundary (the CSV stays whole and the final fields are
/// written); a second SIGINT kills as usual.
mod interrupt {
    use std::sync::atomic::{AtomicBool, Ordering};

    static STOP: AtomicBool = AtomicBool::new(false);

    /// True once SIGINT has arrived.
    pub fn requested() -> bool {
        STOP.load(Ordering::SeqCst)
    }

    #[cfg(unix)]
    pub fn install() {
        const SIGINT: i32 = 2;
        const SIG_DFL: usize = 0;
        extern "C" {
            fn signal(signum: i32, handler: usize) -> usize;
        }
        extern "C" fn on_sigint(_: i32) {
            STOP.store(true, Ordering::SeqCst);
            // SAFETY: signal() is async-signal-safe (POSIX); restores the default action.
            unsafe { signal(SIGINT, SIG_DFL) };
        }
        // SAFETY: installs a handler that only stores to an atomic and calls signal().
        unsafe { signal(SIGINT, on_sigint as extern "C" fn(i32) as usize) };
    }

    #[cfg(not(unix))]
    pub fn install() {}
}

/// Exit status of a run stopped by SIGINT (128 + 2, as a shell reports it).
const EXIT_INTERRUPTED: u8 = 130;

fn main() -> ExitCode {
    let cli = Cli::parse();
    if matches!(cli.command, Command::Run { .. }) {
        interrupt::install();
    }
    let r = match cli.command {
        Command::Run {
            config,
            out,
            threads,
            quiet,
        } => run(&config, &out, threads, quiet),
        Command::Bench {
            sizes,
            threads,
            kernels,
            precisions,
            seconds,
            copy_mib,
            particles,
        } => bench_cmd(
            &sizes,
            &threads,
            &kernels,
            &precisions,
            seconds,
            copy_mib,
            particles,
        ),
        Command::Friction {
            friction,
            agrid,
            tau,
            density,
            viscosity,
            dt,
            ghost_modes,
            box_l,
        } => friction_cmd(
            fluctlb::FluidParams {
                agrid,
                tau,
                density,
                viscosity,
                ..Default::default()
            },
            friction,
            dt.unwrap_or(tau),
            &ghost_modes,
            box_l,
        ),
    };
    match r {
        Ok(()) if interrupt::requested() => ExitCode::from(EXIT_INTERRUPTED),
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fluctlb: error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn friction_cmd(
    fluid: fluctlb::FluidParams,
    friction: f64,
    dt: f64,
    ghost_modes: &str,
    box_l: Option<f64>,
) -> Result<()> {
    let fluid = fluctlb::FluidParams {
        ghost_modes: fluctlb::GhostModes::parse(ghost_modes, "ghost_modes")?,
        ..fluid
    };
    let coupling = fluctlb::CouplingParams {
        friction,
        dt,
        ..Default::default()
    };
    let e = fluctlb::coupling::effective_friction(
        &fluid,
        &coupling,
        fluctlb::coupling::FrictionScan::default(),
    )?;
    let nu = fluid.viscosity / fluid.density * fluid.tau / (fluid.agrid * fluid.agrid);
    let gl = friction * fluid.tau / (fluid.density * fluid.agrid.powi(3));
    println!(
        "lattice nu = {nu:.4}, friction*tau/(density*agrid^3) = {gl:.4}, tau/dt = {}",
        fluid.tau / dt
    );
    println!(
        "g = {:.3} (position average; {:.3} at the most mobile position, {:.3} at the least; \
         mobility spread {:.1} %)",
        e.g_mean,
        e.g_min,
        e.g_max,
        100.0 * e.mobility_spread
    );
    println!("Gamma_eff (infinite box) = {:.6e}", e.gamma_eff);
    if let Some(l) = box_l {
        println!(
            "Gamma_eff (periodic box L = {l}) = {:.6e}",
            e.gamma_eff_in_box(l)
        );
    }
    Ok(())
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Write density and velocity as `{prefix}density_{step}.npy` and `{prefix}velocity_…`.
fn write_fields(fluid: &Fluid, dir: &Path, prefix: &str) -> Result<()> {
    let [nx, ny, nz] = fluid.shape();
    let step = fluid.steps_done();
    npy::write_f64(
        &dir.join(format!("{prefix}density_{step:08}.npy")),
        &[nx, ny, nz],
        &fluid.density_field(),
    )?;
    npy::write_f64(
        &dir.join(format!("{prefix}velocity_{step:08}.npy")),
        &[nx, ny, nz, 3],
        &fluid.velocity_field(),
    )
}

/// Move the .npy files an earlier run left in `dir` to a marked sibling folder, so that every
/// field in `dir` belongs to this run; says so on stderr.
fn move_stale_fields(dir: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    let stale: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "npy"))
        .collect();
    if stale.is_empty() {
        return Ok(());
    }
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let name = dir
        .file_name()
        .map_or("fields".into(), |n| n.to_string_lossy());
    let mut dest = dir.with_file_name(format!("{name}_earlier_run_{stamp}"));
    let mut k = 1;
    while dest.exists() {
        dest = dir.with_file_name(format!("{name}_earlier_run_{stamp}_{k}"));
        k += 1;
    }
    std::fs::create_dir_all(&dest).map_err(io_err(&dest))?;
    for p in &stale {
        let to = dest.join(p.file_name().expect("file name"));
        std::fs::rename(p, &to).map_err(io_err(p))?;
    }
    eprintln!(
        "fluctlb: moved {} .npy file(s) of an earlier run from {} to {}",
        stale.len(),
        dir.display(),
        dest.display()
    );
    Ok(())
}

/// A CSV writer that hands the file whole rows only (a row is written at its newline), so an
/// interrupted or failed run leaves a file that parses.
fn csv_file(path: &Path) -> Result<std::io::LineWriter<std::fs::File>> {
    Ok(std::io::LineWriter::new(
        std::fs::File::create(path).map_err(io_err(path))?,
    ))
}

fn run(config: &Path, out: &Path, threads: Option<usize>, quiet: bool) -> Result<()> {
    let cfg = Config::load(config)?;
    if cfg.particles.is_some() {
        return run_particles(&cfg, out, threads, quiet);
    }
    let params = cfg.fluid_params()?;
    let mut fluid = Fluid::new(params.clone()).map_err(|e| e.in_section("fluid"))?;
    for (face, v) in cfg.walls()? {
        fluid.add_wall(face, v).map_err(|e| e.in_section("wall"))?;
    }
    fluid.set_threads(threads.unwrap_or(cfg.run.threads))?;
    let wave = cfg.init.shear_wave;
    if let Some(w) = wave {
        analysis::set_shear_wave(&mut fluid, w.amplitude, w.mode)?;
    }
    for w in fluid.warnings() {
        eprintln!("fluctlb: warning: {w}");
    }
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let fields_dir = out.join("fields");
    move_stale_fields(&fields_dir)?;
    let csv_path = out.join("observables.csv");
    let mut csv = csv_file(&csv_path)?;
    let header = "step,time,mass,momentum_x,momentum_y,momentum_z,kT_fluid";
    writeln!(
        csv,
        "{header}{}",
        if wave.is_some() {
            ",shear_amplitude"
        } else {
            ""
        }
    )
    .map_err(io_err(&csv_path))?;

    let steps = cfg.run.steps;
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(steps)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} LB steps  {per_sec}  eta {eta}")
            .expect("template"),
    );
    let mut samples: Vec<(f64, f64, f64)> = Vec::new(); // (time, kT, amplitude)
    let tau = params.tau;
    let mut record = |fluid: &Fluid, csv: &mut dyn Write| -> Result<()> {
        let t = fluid.steps_done() as f64 * tau;
        let p = fluid.total_momentum();
        let kt = fluid.kinetic_temperature();
        let amp = wave.map(|w| analysis::shear_wave_amplitude(fluid, w.mode));
        // One write per row: the line writer passes it to the file whole.
        let mut row = format!(
            "{},{t},{:.17e},{:.17e},{:.17e},{:.17e},{:.17e}",
            fluid.steps_done(),
            fluid.total_mass(),
            p[0],
            p[1],
            p[2],
            kt
        );
        if let Some(a) = amp {
            row += &format!(",{a:.17e}");
        }
        writeln!(csv, "{row}").map_err(io_err(&csv_path))?;
        samples.push((t, kt, amp.unwrap_or(0.0)));
        Ok(())
    };
    record(&fluid, &mut csv)?;
    std::fs::create_dir_all(&fields_dir).map_err(io_err(&fields_dir))?;
    for s in 1..=steps {
        if interrupt::requested() {
            break;
        }
        if let Err(e) = fluid.step() {
            bar.abandon();
            if matches!(e, Error::Unstable { .. }) {
                // The last state is what a user needs to see what went wrong.
                write_fields(&fluid, &fields_dir, "unstable_")?;
                eprintln!(
                    "fluctlb: wrote the last fields to {}",
                    fields_dir
                        .join(format!("unstable_*_{:08}.npy", fluid.steps_done()))
                        .display()
                );
            }
            return Err(e);
        }
        if s % cfg.run.output_every == 0 {
            record(&fluid, &mut csv)?;
        }
        if cfg.run.fields_every > 0 && s % cfg.run.fields_every == 0 {
            write_fields(&fluid, &fields_dir, "")?;
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    write_fields(&fluid, &fields_dir, "")?;
    csv.flush().map_err(io_err(&csv_path))?;

    println!("wrote {} and {}", csv_path.display(), fields_dir.display());
    if interrupt::requested() {
        eprintln!(
            "fluctlb: interrupted at LB step {} of {steps}; the CSV and the fields of that step \
             are written",
            fluid.steps_done()
        );
        return Ok(());
    }
    if params.kt > 0.0 && samples.len() > 4 {
        // Second half of the run: the fluid has thermalised (momentum relaxes in ~L²/ν steps at
        // most, but the node-level kT within a few steps).
        // The decaying shear wave carries kinetic energy ρA²/2 per node, i.e. ρA²/6 per
        // degree of freedom: remove it so that only the thermal part is compared with kT.
        let rho_a3 = params.density * params.agrid.powi(3);
        let half: Vec<f64> = samples[samples.len() / 2..]
            .iter()
            .map(|s| s.1 - rho_a3 * s.2 * s.2 / 6.0)
            .collect();
        let blocks = half.len().clamp(2, 10);
        let (m, se) = analysis::block_mean_stderr(&half, blocks);
        let n = fluid.fluid_nodes() as f64;
        println!(
            "fluid kT: measured {m:.5e} ± {se:.1e}, input {:.5e} (x (1 - 1/N) = {:.5e})",
            params.kt,
            params.kt * (1.0 - 1.0 / n)
        );
    }
    if let Some(w) = wave {
        let a0 = samples[0].2.abs();
        // Fit while the wave stands well above the thermal noise of its projection.
        let (t, a): (Vec<f64>, Vec<f64>) = samples
            .iter()
            .filter(|s| s.2 > a0 * (-2.0f64).exp())
            .map(|s| (s.0, s.2))
            .unzip();
        if t.len() >= 3 {
            let k =
                std::f64::consts::TAU * w.mode as f64 / (fluid.shape()[2] as f64 * params.agrid);
            let nu = analysis::viscosity_from_decay(&t, &a, k);
            println!(
                "shear viscosity from the decay of the shear wave: measured {:.5}, input {:.5} ({:+.2} %)",
                nu * params.density,
                params.viscosity,
                100.0 * (nu * params.density / params.viscosity - 1.0)
            );
        }
    }
    Ok(())
}

fn progress(quiet: bool, n: u64, unit: &str) -> ProgressBar {
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(n)
    };
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{bar:40}} {{pos}}/{{len}} {unit}  {{per_sec}}  eta {{eta}}"
        ))
        .expect("template"),
    );
    bar
}

/// Groups of particles with their own correlators, so the VACF has an error bar.
const VACF_GROUPS: usize = 8;

fn run_particles(cfg: &Config, out: &Path, threads: Option<usize>, quiet: bool) -> Result<()> {
    let pc = cfg.particles.as_ref().expect("particles section");
    let params = cfg.fluid_params()?;
    let mut fluid = Fluid::new(params.clone()).map_err(|e| e.in_section("fluid"))?;
    for (face, v) in cfg.walls()? {
        fluid.add_wall(face, v).map_err(|e| e.in_section("wall"))?;
    }
    fluid.set_threads(threads.unwrap_or(cfg.run.threads))?;
    for w in fluid.warnings() {
        eprintln!("fluctlb: warning: {w}");
    }
    let mut sys = pc.build(fluid)?;
    if let fluctlb::md::Solvent::Lattice { coupling, .. } = &sys.solvent {
        for w in coupling.warnings() {
            eprintln!("fluctlb: warning: {w}");
        }
    }
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let csv_path = out.join("particles.csv");
    let mut csv = csv_file(&csv_path)?;
    writeln!(
        csv,
        "step,time,kT_particles,momentum_x,momentum_y,momentum_z,msd"
    )
    .map_err(io_err(&csv_path))?;
    let steps = cfg.run.steps;
    let dt = sys.dt();
    let n = sys.len();
    let groups = VACF_GROUPS.min(n).max(1);
    let per = n / groups;
    let levels = ((steps.max(32) as f64 / 16.0).log2().ceil() as usize + 1).max(2);
    let mut corr: Vec<Correlator> = if cfg.analysis.vacf && per > 0 {
        (0..groups)
            .map(|_| Correlator::new(3 * per, 16, levels, dt))
            .collect()
    } else {
        Vec::new()
    };
    let mut buf = vec![0.0; 3 * per];
    let start = sys.unwrapped.clone();
    let mut samples: Vec<(f64, f64, f64)> = Vec::new(); // (time, kT, msd)
    let mut group_msd: Vec<Vec<f64>> = vec![Vec::new(); groups];
    let bar = progress(quiet, steps, "MD steps");
    let mut done = 0;
    for step in 1..=steps {
        if interrupt::requested() {
            break;
        }
        sys.step()?;
        done = step;
        if cfg.analysis.vacf && per > 0 {
            for (g, c) in corr.iter_mut().enumerate() {
                for p in 0..per {
                    buf[3 * p..3 * p + 3].copy_from_slice(&sys.velocities[g * per + p]);
                }
                c.push(&buf);
            }
        }
        if step % cfg.run.output_every == 0 {
            let t = step as f64 * dt;
            let (kt, msd) = (
                sys.particle_temperature(),
                md_obs::msd(&start, &sys.unwrapped),
            );
            let p = sys.total_momentum();
            writeln!(
                csv,
                "{step},{t},{kt:.10e},{:.10e},{:.10e},{:.10e},{msd:.10e}",
                p[0], p[1], p[2]
            )
            .map_err(io_err(&csv_path))?;
            samples.push((t, kt, msd));
            for (g, gm) in group_msd.iter_mut().enumerate() {
                let r = g * per..(g + 1) * per;
                gm.push(md_obs::msd(&start[r.clone()], &sys.unwrapped[r]));
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    csv.flush().map_err(io_err(&csv_path))?;
    println!("wrote {}", csv_path.display());
    if interrupt::requested() {
        eprintln!("fluctlb: interrupted at MD step {done} of {steps}; the CSV is written");
        return Ok(());
    }
    let kt_in = params.kt;
    if samples.len() >= 4 {
        let half = &samples[samples.len() / 2..];
        let kts: Vec<f64> = half.iter().map(|s| s.1).collect();
        let (m, se) = analysis::block_mean_stderr(&kts, kts.len().clamp(2, 10));
        println!(
            "particle kT: measured {m:.5e} ± {se:.1e}, input {kt_in:.5e} ({:+.2} %)",
            100.0 * (m / kt_in - 1.0)
        );
        let (t, msd): (Vec<f64>, Vec<f64>) = half.iter().map(|s| (s.0, s.2)).unzip();
        let d = analysis::linear_fit(&t, &msd).1 / 6.0;
        // Standard error from the spread of the slopes of the particle groups.
        let h0 = samples.len() / 2;
        let dg: Vec<f64> = group_msd
            .iter()
            .map(|gm| analysis::linear_fit(&t, &gm[h0..]).1 / 6.0)
            .collect();
        let dse = if groups > 1 {
            let m = dg.iter().sum::<f64>() / groups as f64;
            (dg.iter().map(|x| (x - m).powi(2)).sum::<f64>() / ((groups - 1) * groups) as f64)
                .sqrt()
        } else {
            f64::NAN
        };
        print!("self-diffusion D from the MSD (second half): {d:.4e} ± {dse:.1e}");
        let cubic = params.shape[0] == params.shape[1] && params.shape[1] == params.shape[2];
        if cfg.analysis.measure_friction && pc.solvent == "lb" && cubic {
            let cp = fluctlb::CouplingParams {
                friction: pc.friction,
                dt,
                ..Default::default()
            };
            // Position-averaged over the lattice cell: what a diffusing particle samples.
            let e = fluctlb::coupling::effective_friction(
                &params,
                &cp,
                fluctlb::coupling::FrictionScan::default(),
            )?;
            let l = params.shape[0] as f64 * params.agrid;
            let inv = 1.0 / e.gamma_eff_in_box(l);
            println!(
                "; predicted kT/Gamma_eff(L) = {:.4e} ({:+.1} %) with g = {:.3} (position average, \
                 fluctlb friction; {:.2} to {:.2} over the cell)",
                kt_in * inv,
                100.0 * (d / (kt_in * inv) - 1.0),
                e.g_mean,
                e.g_min,
                e.g_max
            );
        } else {
            println!();
        }
    }
    if cfg.analysis.vacf && per > 0 {
        let results: Vec<Vec<(f64, f64)>> = corr.iter().map(|c| c.result()).collect();
        let vpath = out.join("vacf.csv");
        let mut v = csv_file(&vpath)?;
        let rho = params.density;
        let nu = params.viscosity / rho;
        let d_tail = samples.last().map_or(0.0, |s| s.2 / (6.0 * s.0));
        writeln!(v, "lag,vacf,stderr,tail_theory").map_err(io_err(&vpath))?;
        for (li, &(lag, _)) in results[0].iter().enumerate() {
            let vals: Vec<f64> = results.iter().map(|r| r[li].1).collect();
            let m = vals.iter().sum::<f64>() / groups as f64;
            let se = if groups > 1 {
                (vals.iter().map(|x| (x - m).powi(2)).sum::<f64>() / ((groups - 1) * groups) as f64)
                    .sqrt()
            } else {
                0.0
            };
            let th = if lag > 0.0 {
                analysis::vacf_tail(kt_in, rho, d_tail, nu, lag)
            } else {
                f64::NAN
            };
            writeln!(v, "{lag},{m:.8e},{se:.3e},{th:.8e}").map_err(io_err(&vpath))?;
        }
        v.flush().map_err(io_err(&vpath))?;
        println!("wrote {}", vpath.display());
        if let Some([t1, t2]) = cfg.analysis.tail_window {
            let ratios: Vec<f64> = results
                .iter()
                .map(|r| {
                    let pts: Vec<&(f64, f64)> =
                        r.iter().filter(|(t, _)| *t >= t1 && *t <= t2).collect();
                    pts.iter().map(|p| p.1).sum::<f64>()
                        / pts
                            .iter()
                            .map(|p| analysis::vacf_tail(kt_in, rho, d_tail, nu, p.0))
                            .sum::<f64>()
                })
                .collect();
            let m = ratios.iter().sum::<f64>() / groups as f64;
            let se = (ratios.iter().map(|x| (x - m).powi(2)).sum::<f64>()
                / ((groups.max(2) - 1) * groups) as f64)
                .sqrt();
            println!(
                "VACF tail over t in [{t1}, {t2}]: measured / (kT/12rho)[pi (D+nu) t]^(-3/2) = {m:.3} ± {se:.3}"
            );
        }
    }
    Ok(())
}

fn bench_cmd(
    sizes: &[usize],
    threads: &[usize],
    kernels: &[String],
    precisions: &[String],
    seconds: f64,
    copy_mib: usize,
    particles: usize,
) -> Result<()> {
    let precisions: Vec<Precision> = precisions
        .iter()
        .map(|p| Precision::parse(p, "--precision"))
        .collect::<Result<_>>()?;
    let kernels: Vec<Kernel> = kernels
        .iter()
        .map(|k| match k.as_str() {
            "deterministic" => Ok(Kernel::Deterministic),
            other => NoiseKind::parse(other, "--kernel").map(Kernel::Fluctuating),
        })
        .collect::<Result<_>>()?;
    if let Some(t) = threads.iter().find(|&&t| t == 0) {
        return Err(Error::param(
            "--threads",
            t,
            "each thread count must be >= 1 (bench times the counts it is given)",
        ));
    }
    if copy_mib == 0 {
        return Err(Error::param("--copy-mib", copy_mib, "must be >= 1"));
    }
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(Error::param(
            "--seconds",
            seconds,
            "must be a finite number > 0",
        ));
    }
    let copy_bytes = 2 * copy_mib as u128 * (1 << 20);
    memory::check_bytes(
        "--copy-mib",
        &copy_mib.to_string(),
        copy_bytes,
        "two copy buffers",
    )?;
    let (variant, avail) = bench::kernel_variant()?;
    let avail: Vec<&str> = avail.iter().map(|k| k.name()).collect();
    println!(
        "kernel variant: {} (this CPU runs: {}; FLUCTLB_KERNEL forces one)",
        variant.name(),
        avail.join(", ")
    );
    for &p in &precisions {
        println!(
            "bytes moved per node update: {} (19 {} read + 19 written)",
            bench::bytes_per_node(p),
            p.name()
        );
    }
    let mut bound = Vec::new();
    for &t in threads {
        let bw = bench::copy_bandwidth(t, copy_mib, 5);
        let b = bw * 1e9 / BYTES_PER_NODE / 1e6;
        println!(
            "copy bandwidth, {t} thread(s): {bw:.1} GB/s -> bound {b:.1} MLUPS (f64), {:.1} \
             MLUPS (f32)",
            2.0 * b
        );
        bound.push((t, b));
    }
    println!(
        "{:>6} {:>8} {:>22} {:>9} {:>9} {:>9}",
        "size", "threads", "kernel", "MLUPS", "GB/s", "of bound"
    );
    for &s in sizes {
        for &(t, b) in &bound {
            for &p in &precisions {
                // The bound scales with the bytes a node update moves.
                let (bytes, bp) = (
                    bench::bytes_per_node(p),
                    b * BYTES_PER_NODE / bench::bytes_per_node(p),
                );
                for &k in &kernels {
                    let m = bench::mlups_in(s, t, k, p, seconds)?;
                    let name = match p {
                        Precision::F64 => k.name(),
                        Precision::F32 => format!("{}-f32", k.name()),
                    };
                    println!(
                        "{:>6} {:>8} {:>22} {:>9.1} {:>9.1} {:>9.2}",
                        format!("{s}^3"),
                        t,
                        name,
                        m,
                        m * bytes / 1e3,
                        m / bp
                    );
                }
            }
        }
    }
    if particles > 0 {
        for &t in threads {
            let (ns, ms, step) = bench::coupling_cost(particles, 32, t, seconds)?;
            println!(
                "coupling, {particles} particles in 32^3, {t} thread(s): {ns:.1} ns per particle per MD step \
                 + {ms:.2} ms per LB step for the node velocities ({:.0} % of the {step:.2} ms step)",
                100.0 * ms / step
            );
        }
    }
    Ok(())
}
