//! `fluctlb`: run a TOML configuration, or benchmark the kernel.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use fluctlb::analysis;
use fluctlb::bench::{self, Kernel, BYTES_PER_NODE};
use fluctlb::io::{config::Config, npy};
use fluctlb::{Error, Fluid, NoiseKind, Result};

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
    /// Run a TOML configuration; writes observables.csv and .npy fields into --out.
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
        /// Thread counts.
        #[arg(long = "threads", default_values_t = vec![1, 2])]
        threads: Vec<usize>,
        /// Kernels: deterministic, uniform, gaussian.
        #[arg(long = "kernel", default_values_t = vec!["deterministic".to_string(), "uniform".to_string(), "gaussian".to_string()])]
        kernels: Vec<String>,
        /// Seconds per measurement.
        #[arg(long, default_value_t = 1.5)]
        seconds: f64,
        /// Size of each copy buffer in MiB (must exceed the last-level cache).
        #[arg(long, default_value_t = 1024)]
        copy_mib: usize,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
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
            seconds,
            copy_mib,
        } => bench_cmd(&sizes, &threads, &kernels, seconds, copy_mib),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fluctlb: error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.display().to_string(),
        source,
    }
}

fn write_fields(fluid: &Fluid, dir: &Path) -> Result<()> {
    let [nx, ny, nz] = fluid.shape();
    let step = fluid.steps_done();
    npy::write_f64(
        &dir.join(format!("density_{step:08}.npy")),
        &[nx, ny, nz],
        &fluid.density_field(),
    )?;
    npy::write_f64(
        &dir.join(format!("velocity_{step:08}.npy")),
        &[nx, ny, nz, 3],
        &fluid.velocity_field(),
    )
}

fn run(config: &Path, out: &Path, threads: Option<usize>, quiet: bool) -> Result<()> {
    let cfg = Config::load(config)?;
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
    let csv_path = out.join("observables.csv");
    let mut csv =
        std::io::BufWriter::new(std::fs::File::create(&csv_path).map_err(io_err(&csv_path))?);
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
        write!(
            csv,
            "{},{t},{:.17e},{:.17e},{:.17e},{:.17e},{:.17e}",
            fluid.steps_done(),
            fluid.total_mass(),
            p[0],
            p[1],
            p[2],
            kt
        )
        .and_then(|_| match amp {
            Some(a) => writeln!(csv, ",{a:.17e}"),
            None => writeln!(csv),
        })
        .map_err(io_err(&csv_path))?;
        samples.push((t, kt, amp.unwrap_or(0.0)));
        Ok(())
    };
    record(&fluid, &mut csv)?;
    let fields_dir = out.join("fields");
    std::fs::create_dir_all(&fields_dir).map_err(io_err(&fields_dir))?;
    for s in 1..=steps {
        fluid.step()?;
        if s % cfg.run.output_every == 0 {
            record(&fluid, &mut csv)?;
        }
        if cfg.run.fields_every > 0 && s % cfg.run.fields_every == 0 {
            write_fields(&fluid, &fields_dir)?;
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    write_fields(&fluid, &fields_dir)?;
    csv.flush().map_err(io_err(&csv_path))?;

    println!("wrote {} and {}", csv_path.display(), fields_dir.display());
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

fn bench_cmd(
    sizes: &[usize],
    threads: &[usize],
    kernels: &[String],
    seconds: f64,
    copy_mib: usize,
) -> Result<()> {
    let kernels: Vec<Kernel> = kernels
        .iter()
        .map(|k| match k.as_str() {
            "deterministic" => Ok(Kernel::Deterministic),
            other => NoiseKind::parse(other, "--kernel").map(Kernel::Fluctuating),
        })
        .collect::<Result<_>>()?;
    println!("bytes moved per node update: {BYTES_PER_NODE} (19 f64 read + 19 written)");
    let mut bound = Vec::new();
    for &t in threads {
        let bw = bench::copy_bandwidth(t, copy_mib, 5);
        let b = bw * 1e9 / BYTES_PER_NODE / 1e6;
        println!("copy bandwidth, {t} thread(s): {bw:.1} GB/s -> bound {b:.1} MLUPS");
        bound.push((t, b));
    }
    println!(
        "{:>6} {:>8} {:>22} {:>9} {:>9} {:>9}",
        "size", "threads", "kernel", "MLUPS", "GB/s", "of bound"
    );
    for &s in sizes {
        for &(t, b) in &bound {
            for &k in &kernels {
                let m = bench::mlups(s, t, k, seconds)?;
                println!(
                    "{:>6} {:>8} {:>22} {:>9.1} {:>9.1} {:>9.2}",
                    format!("{s}^3"),
                    t,
                    k.name(),
                    m,
                    m * BYTES_PER_NODE / 1e3,
                    m / b
                );
            }
        }
    }
    Ok(())
}
