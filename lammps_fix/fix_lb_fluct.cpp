// fix lb/fluct: argument parsing, unit conversion and forwarding to the fluctlb C ABI.
//
//   fix ID group lb/fluct agrid A tau T density RHO viscosity ETA kT KT friction GAMMA seed S
//       [bulk_viscosity ETAB] [ghost zero|trt] [noise gaussian|uniform] [precision f64|f32]
//       [force_density FX FY FZ] [wall FACE [velocity VX VY VZ]] [friction_type T GAMMA]
//       [output N FILE] [threads N] [effective_friction yes|no]
//
// The physics keywords (every key of the engine's parameter builder) are forwarded as text to
// fluctlb_params_set: the engine parses them and names a bad key or value. The fix keeps what
// is host glue: the keywords of LAMMPS objects (wall, friction_type, output, effective_friction),
// the requirement to give agrid, tau, density, viscosity, kT, friction and seed (lattice-unit
// defaults mean nothing in a unit style), the grid from the box and dt from the timestep.
//
// The engine works in the consistent units of the unit style (energy = mass*length^2/time^2):
// kT is divided by mvv2e, forces are converted with ftm2v. Coupling happens in post_force with
// the half-step velocities of velocity Verlet (docs/physics.md §7); the engine counts the
// steps (each post_force is the next one), so the fluid takes momentum and steps once per MD
// step, and keeps the momentum books for the integrator it is told (velocity Verlet).

#include "fix_lb_fluct.h"

#include "atom.h"
#include "comm.h"
#include "compute.h"
#include "domain.h"
#include "error.h"
#include "force.h"
#include "group.h"
#include "modify.h"
#include "update.h"
#include "utils.h"

#include "fluctlb.h"

#include <algorithm>
#include <array>
#include <cerrno>
#include <climits>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <sstream>

using namespace LAMMPS_NS;
using namespace FixConst;

static const char *FACES[6] = {"xlo", "xhi", "ylo", "yhi", "zlo", "zhi"};

// The engine's limits on Γτ/(ρa³) (src/coupling/mod.rs FRICTION_REFUSE, FRICTION_WARN), here
// applied to the per-node load Σ w_i Γ_i τ/(ρa³) of the atoms around a node.
static const double LOAD_REFUSE = 2.0;
static const double LOAD_WARN = 0.3;
// Several atoms on one node (a rigid raspberry): measured -2 to -3 % in kT from a load of 0.15
// (README, "Dense raspberries"; examples/lammps/raspberry_temperature.py).
static const double LOAD_WARN_SHARED = 0.15;

// Energy unit of each unit style, for messages about kT.
static const char *energy_unit(const char *style)
{
  static const char *names[][2] = {{"lj", "epsilon"},
                                   {"real", "kcal/mol"},
                                   {"metal", "eV"},
                                   {"si", "J"},
                                   {"cgs", "erg"},
                                   {"electron", "Hartree"},
                                   {"micro", "pg um^2/us^2"},
                                   {"nano", "ag nm^2/ns^2"}};
  for (auto &n : names)
    if (std::strcmp(style, n[0]) == 0) return n[1];
  return "energy units";
}

FixLbFluct::FixLbFluct(LAMMPS *lmp, int narg, char **arg) : Fix(lmp, narg, arg)
{
  check_box();
  if (update->whichflag == 2 || std::strcmp(update->integrate_style, "verlet") != 0)
    error->all(FLERR, "Fix lb/fluct needs run_style verlet (got {})", update->integrate_style);

  if (!builder) error->all(FLERR, "Fix lb/fluct: out of memory");

  auto integer = [&](const char *kw, const char *s) {
    char *end = nullptr;
    errno = 0;
    long long v = std::strtoll(s, &end, 10);
    if (end == s || *end != '\0' || errno == ERANGE || v < 0)
      error->all(FLERR, "Fix lb/fluct: {} expects a whole number >= 0, got '{}'", kw, s);
    return v;
  };
  auto number = [&](const char *kw, const char *s) {
    char *end = nullptr;
    errno = 0;
    double v = std::strtod(s, &end);
    if (end == s || *end != '\0' || errno == ERANGE)
      error->all(FLERR, "Fix lb/fluct: {} expects a number, got '{}'", kw, s);
    return v;
  };
  auto need = [&](int i, int n, const char *kw) {
    if (i + n >= narg) error->all(FLERR, "Fix lb/fluct: {} needs {} value(s)", kw, n);
  };

  bool have[7] = {false, false, false, false, false, false, false};
  const char *required[7] = {"agrid", "tau", "density", "viscosity", "kT", "friction", "seed"};
  std::vector<Wall> walls;

  int i = 3;
  while (i < narg) {
    const char *kw = arg[i];
    if (std::strcmp(kw, "wall") == 0) {
      need(i, 1, kw);
      Wall w{-1, {0.0, 0.0, 0.0}};
      for (int f = 0; f < 6; f++)
        if (std::strcmp(arg[i + 1], FACES[f]) == 0) w.face = f;
      if (w.face < 0)
        error->all(FLERR, "Fix lb/fluct: wall must be xlo, xhi, ylo, yhi, zlo or zhi, got '{}'",
                   arg[i + 1]);
      i += 2;
      if (i < narg && std::strcmp(arg[i], "velocity") == 0) {
        need(i, 3, "wall velocity");
        for (int a = 0; a < 3; a++) w.v[a] = number("wall velocity", arg[i + 1 + a]);
        i += 4;
      }
      for (auto &o : walls)
        if (o.face == w.face)
          error->all(FLERR, "Fix lb/fluct: wall {} given twice: give each face once",
                     FACES[w.face]);
      walls.push_back(w);
    } else if (std::strcmp(kw, "output") == 0) {
      need(i, 2, kw);
      output_every = (int) integer(kw, arg[i + 1]);
      if (output_every < 1)
        error->all(FLERR, "Fix lb/fluct: output N must be >= 1, got '{}'", arg[i + 1]);
      output_file = arg[i + 2];
      i += 3;
    } else if (std::strcmp(kw, "friction_type") == 0) {
      need(i, 2, kw);
      long long t = integer(kw, arg[i + 1]);
      if (t < 1 || t > atom->ntypes)
        error->all(FLERR, "Fix lb/fluct: friction_type type must be 1..{}, got '{}'", atom->ntypes,
                   arg[i + 1]);
      type_friction.resize(atom->ntypes + 1, 0.0);
      type_friction[t] = number(kw, arg[i + 2]);
      if (type_friction[t] == 0.0)
        error->all(FLERR, "Fix lb/fluct: friction_type {} must be > 0, got 0", t);
      per_type = true;
      i += 3;
    } else if (std::strcmp(kw, "effective_friction") == 0) {
      need(i, 1, kw);
      if (std::strcmp(arg[i + 1], "yes") == 0) want_friction = true;
      else if (std::strcmp(arg[i + 1], "no") == 0) want_friction = false;
      else
        error->all(FLERR, "Fix lb/fluct: effective_friction must be yes or no, got '{}'",
                   arg[i + 1]);
      i += 2;
    } else if (std::strcmp(kw, "shape") == 0 || std::strcmp(kw, "dt") == 0) {
      error->all(FLERR, "Fix lb/fluct: {} is not a keyword of the fix: {}", kw,
                 kw[0] == 's' ? "the grid is the box divided by agrid" : "dt is the timestep");
    } else {
      // A key of the engine's schema, forwarded as written (force_density takes 3 values).
      int n = std::strcmp(kw, "force_density") == 0 ? 3 : 1;
      need(i, n, kw);
      std::string value = arg[i + 1];
      for (int a = 1; a < n; a++) value += std::string(" ") + arg[i + 1 + a];
      set(kw, value);
      for (int k = 0; k < 7; k++)
        if (std::strcmp(kw, required[k]) == 0) have[k] = true;
      if (std::strcmp(kw, "kT") == 0) kt_arg = value;
      if (std::strcmp(kw, "threads") == 0) threads_given = true;
      i += 1 + n;
    }
  }
  for (int k = 0; k < 7; k++)
    if (!have[k]) error->all(FLERR, "Fix lb/fluct: missing required keyword {}", required[k]);

  // The engine's values of what the fix converts or uses itself.
  agrid = get_number("agrid");
  tau = get_number("tau");
  friction = get_number("friction");
  // The grid follows from the box: a whole number of nodes along each axis (checked by the
  // engine).
  uint64_t shape[3];
  check(fluctlb_grid_shape(domain->prd, agrid, shape), "box");
  set("shape", fmt::format("{} {} {}", shape[0], shape[1], shape[2]));
  if (comm->nprocs > 1) make_transport(shape);
  // Walls go with non-periodic boundaries and vice versa.
  bool wall_axis[3] = {false, false, false};
  for (auto &w : walls) wall_axis[w.face / 2] = true;
  for (int a = 0; a < 3; a++) {
    if (wall_axis[a] && domain->periodicity[a])
      error->all(FLERR, "Fix lb/fluct: a wall along {} needs a non-periodic {} boundary", "xyz"[a],
                 "xyz"[a]);
    if (!wall_axis[a] && !domain->periodicity[a])
      error->all(FLERR, "Fix lb/fluct: the non-periodic {} boundary needs wall {}lo or {}hi",
                 "xyz"[a], "xyz"[a], "xyz"[a]);
  }
  // The engine walls both faces of a walled axis: say so when only one is given.
  bool face_given[6] = {false, false, false, false, false, false};
  for (auto &w : walls) face_given[w.face] = true;
  for (int f = 0; f < 6; f++)
    if (face_given[f] && !face_given[f ^ 1] && comm->me == 0)
      error->warning(FLERR,
                     "Fix lb/fluct: wall {} without wall {}: the fluid's {} face is a wall at "
                     "rest too (both faces of a walled axis are walls)",
                     FACES[f], FACES[f ^ 1], FACES[f ^ 1]);
  for (int a = 0; a < 3; a++) {
    box_lo[a] = domain->boxlo[a];
    box_hi[a] = domain->boxhi[a];
  }

  // Units: the engine works in the unit style's consistent units (energy = mass*length^2/time^2).
  mvv2e = force->mvv2e;
  ftm2v = force->ftm2v;
  set("kT", g17(get_number("kT") / mvv2e));
  {
    const char *text = get("force_density");
    double fd[3];
    char *end = nullptr;
    for (int a = 0; a < 3; a++) {
      fd[a] = std::strtod(text, &end) * ftm2v;
      text = end;
    }
    set("force_density", g17(fd[0]) + " " + g17(fd[1]) + " " + g17(fd[2]));
  }
  dt = update->dt;
  set("dt", g17(dt));
  // Threads: `threads N`, else LAMMPS's OpenMP threads per rank (OMP_NUM_THREADS, -pk omp N).
  if (!threads_given) set("threads", std::to_string(std::max(comm->nthreads, 1)));
  threads_now = (uint32_t) std::strtoul(get("threads"), nullptr, 10);

  // Per-type friction: unset types take the global value; index 0 holds the global one, so the
  // engine's check below names friction[T] for type T.
  if (per_type) {
    type_friction[0] = friction;
    for (size_t t = 1; t < type_friction.size(); t++)
      if (type_friction[t] == 0.0) type_friction[t] = friction;
  }

  walls_ = walls;
  create();
  if (per_type &&
      fluctlb_solvent_check_frictions(solvent, type_friction.size(), type_friction.data())) {
    std::string msg = fluctlb_last_error(solvent);
    fluctlb_solvent_free(solvent);    // the destructor does not run after a throw here
    solvent = nullptr;
    error->all(FLERR, "Fix lb/fluct (friction_type): {}", msg);
  }

  if (!output_file.empty() && comm->me == 0) {
    out = std::fopen(output_file.c_str(), "w");
    if (!out) {
      fluctlb_solvent_free(solvent);    // the destructor does not run after a throw here
      solvent = nullptr;
      error->one(FLERR, "Fix lb/fluct: cannot open output file {}", output_file);
    }
    std::fprintf(out,
                 "step,fluid_kT,fluid_px,fluid_py,fluid_pz,total_px,total_py,total_pz,"
                 "fluid_mass\n");
  }
  if (want_friction) {
    // g and Γ_eff of a point atom for these parameters (engine measurement, ~1–5 s), in the
    // vector as f_ID[10] (Γ_eff in this box, Hasimoto's correction for a cube of the mean
    // edge) and f_ID[11] (g).
    double o[5];
    double edge = std::cbrt(domain->prd[0] * domain->prd[1] * domain->prd[2]);
    check(fluctlb_solvent_effective_friction(solvent, edge, o), "effective_friction");
    friction_g = o[0];
    friction_box = o[4];
    if (comm->me == 0)
      utils::logmesg(lmp,
                     "Fix lb/fluct: effective friction of a point atom: g = {:.4g} "
                     "({:.4g} to {:.4g} over the lattice cell), Gamma_eff = {:.6g} in an "
                     "infinite box, {:.6g} in this box (f_ID[10]; 1/Gamma_eff = "
                     "1/friction + 1/(g viscosity agrid) - 2.837/(6 pi viscosity L))\n",
                     o[0], o[1], o[2], o[3], o[4]);
  }
  if (comm->me == 0) {
    uint32_t nt = 0;
    check(fluctlb_solvent_threads(solvent, &nt), "threads");
    utils::logmesg(lmp, "Fix lb/fluct: the fluid runs on {} thread(s) ({})\n", nt,
                   threads_given ? "threads keyword" : "LAMMPS's OpenMP threads per rank");
  }

  // f_ID[9]: the coupled atoms' temperature as LAMMPS's own `compute temp` on the fix's group
  // counts it (dof 3N − 3, less what fix rigid / shake constrain), as fix langevin and fix nvt do.
  id_temp = std::string(id) + "_lb_temp";
  modify->add_compute(fmt::format("{} {} temp", id_temp, group->names[igroup]));

  restart_global = 1;
  vector_flag = 1;
  size_vector = 14;
  global_freq = 1;
  extvector = 0;
  nevery = 1;
  // The scalar: energy the coupling took from the atoms (fix langevin tally yes): ecouple and
  // econserve, or with fix_modify energy yes part of pe (then not in ecouple, see init()).
  scalar_flag = 1;
  extscalar = 1;
  ecouple_flag = 1;
  energy_global_flag = 1;
}

// Forward key = value to the engine's builder; a key or value it refuses is an error naming it.
void FixLbFluct::set(const char *key, const std::string &value)
{
  if (fluctlb_params_set(builder.get(), key, value.c_str()) != FLUCTLB_OK)
    error->all(FLERR, "Fix lb/fluct: {}", fluctlb_params_last_error(builder.get()));
}

// The builder's value of `key` as text (valid until the next builder call).
const char *FixLbFluct::get(const char *key)
{
  const char *v = nullptr;
  if (fluctlb_params_get(builder.get(), key, &v) != FLUCTLB_OK)
    error->all(FLERR, "Fix lb/fluct: {}", fluctlb_params_last_error(builder.get()));
  return v;
}

double FixLbFluct::get_number(const char *key)
{
  return std::strtod(get(key), nullptr);
}

// A double as text that the engine reads back to the same bits.
std::string FixLbFluct::g17(double v)
{
  return fmt::format("{:.17g}", v);
}

// The engine's transport over MPI (the world's duplicate `lbcomm`, ranks renumbered as the
// engine numbers the blocks): byte messages, errors returned rather than aborting.
static int lb_sendrecv(void *ctx, const uint8_t *send, size_t send_len, int32_t to, uint8_t *recv,
                       size_t recv_len, int32_t from, int32_t tag)
{
  if (send_len > (size_t) INT_MAX || recv_len > (size_t) INT_MAX) return -1;
  MPI_Comm c = *static_cast<MPI_Comm *>(ctx);
  return MPI_Sendrecv(send, (int) send_len, MPI_BYTE, to, tag, recv, (int) recv_len, MPI_BYTE, from,
                      tag, c, MPI_STATUS_IGNORE);
}

// The same exchange started (MPI_Irecv + MPI_Isend, both requests in one handle) and finished
// (MPI_Waitall): the engine updates the interior of its block meanwhile.
static int lb_start_sendrecv(void *ctx, const uint8_t *send, size_t send_len, int32_t to,
                             uint8_t *recv, size_t recv_len, int32_t from, int32_t tag,
                             void **request)
{
  if (send_len > (size_t) INT_MAX || recv_len > (size_t) INT_MAX) return -1;
  MPI_Comm c = *static_cast<MPI_Comm *>(ctx);
  auto *r = new MPI_Request[2];
  int e = MPI_Irecv(recv, (int) recv_len, MPI_BYTE, from, tag, c, &r[0]);
  if (e != MPI_SUCCESS) {
    delete[] r;
    return e;
  }
  e = MPI_Isend(send, (int) send_len, MPI_BYTE, to, tag, c, &r[1]);
  if (e != MPI_SUCCESS) {
    // The engine frees the receive buffer on failure: take the receive back first.
    MPI_Cancel(&r[0]);
    MPI_Wait(&r[0], MPI_STATUS_IGNORE);
    delete[] r;
    return e;
  }
  *request = r;
  return 0;
}

static int lb_finish_sendrecv(void *, void *request)
{
  auto *r = static_cast<MPI_Request *>(request);
  int e = MPI_Waitall(2, r, MPI_STATUSES_IGNORE);
  delete[] r;
  return e;
}

static int lb_allgather(void *ctx, const uint8_t *send, size_t len, uint8_t *recv)
{
  if (len > (size_t) INT_MAX) return -1;
  MPI_Comm c = *static_cast<MPI_Comm *>(ctx);
  return MPI_Allgather(send, (int) len, MPI_BYTE, recv, (int) len, MPI_BYTE, c);
}

static std::array<uint64_t, 3> parts_of(const int *grid)
{
  return {(uint64_t) grid[0], (uint64_t) grid[1], (uint64_t) grid[2]};
}

// The fluid follows LAMMPS's brick of sub-domains (comm->procgrid, comm->xsplit/ysplit/zsplit):
// each rank owns the fluid nodes whose centres lie in its sub-box (fluctlb_grid_cuts). Engine
// block r is the one at (r mod px, r/px mod py, r/(px py)); LAMMPS numbers its ranks its own
// way (comm->myloc), so the fix talks to the engine on `world` split with that order.
void FixLbFluct::make_transport(const uint64_t *shape)
{
  if (comm->style != Comm::BRICK || comm->layout == Comm::LAYOUT_TILED)
    error->all(FLERR,
               "Fix lb/fluct on {} MPI ranks needs comm_style brick (got tiled): the fluid is "
               "split like LAMMPS's brick of sub-domains",
               comm->nprocs);
  for (int a = 0; a < 3; a++) procgrid[a] = comm->procgrid[a];
  double *split[3] = {comm->xsplit, comm->ysplit, comm->zsplit};
  splits.clear();
  cuts.clear();
  for (int a = 0; a < 3; a++) {
    std::vector<uint64_t> c(procgrid[a] + 1);
    splits.insert(splits.end(), split[a], split[a] + procgrid[a] + 1);
    if (fluctlb_grid_cuts(shape[a], procgrid[a], split[a], c.data()) != FLUCTLB_OK)
      error->all(FLERR, "Fix lb/fluct: the {} processor slabs along {} ({} nodes of agrid {}): {}",
                 procgrid[a], "xyz"[a], shape[a], agrid, fluctlb_last_error(nullptr));
    cuts.insert(cuts.end(), c.begin(), c.end());
  }
  if (lbcomm == MPI_COMM_NULL) {
    int key = comm->myloc[0] + procgrid[0] * (comm->myloc[1] + procgrid[1] * comm->myloc[2]);
    MPI_Comm_split(world, 0, key, &lbcomm);
    MPI_Comm_set_errhandler(lbcomm, MPI_ERRORS_RETURN);
  }
  int rank = 0, size = 0;
  MPI_Comm_rank(lbcomm, &rank);
  MPI_Comm_size(lbcomm, &size);
  transport = FluctlbTransport{
      &lbcomm, rank, size, lb_sendrecv, lb_allgather, lb_start_sendrecv, lb_finish_sendrecv};
}

// The fluid is not re-partitioned: refuse a changed brick (balance, fix balance) or a switch to
// comm_style tiled. The splits are the same on every rank, so every rank refuses together.
void FixLbFluct::check_split(const char *when)
{
  if (comm->nprocs == 1) return;
  if (comm->style != Comm::BRICK || comm->layout == Comm::LAYOUT_TILED)
    error->all(FLERR,
               "Fix lb/fluct on {} MPI ranks needs comm_style brick (got tiled {}): the fluid is "
               "split like LAMMPS's brick of sub-domains",
               comm->nprocs, when);
  bool same = true;
  double *split[3] = {comm->xsplit, comm->ysplit, comm->zsplit};
  size_t k = 0;
  for (int a = 0; a < 3; a++) {
    same = same && comm->procgrid[a] == procgrid[a];
    for (int p = 0; same && p <= procgrid[a]; p++) same = split[a][p] == splits[k++];
  }
  if (!same)
    error->all(FLERR,
               "Fix lb/fluct: the MPI sub-domains changed {} (balance or fix balance, or a new "
               "processors grid): the fluid, split once like the sub-domains when the fix was "
               "defined, is not re-partitioned; do not balance with fix lb/fluct on several ranks",
               when);
}

// (Re)create the engine from the builder and walls_; all parameter checks happen in the engine.
void FixLbFluct::create()
{
  fluctlb_solvent_free(solvent);
  solvent = nullptr;
  int rc = comm->nprocs > 1
      ? fluctlb_solvent_new_split(builder.get(), &transport, parts_of(procgrid).data(), cuts.data(),
                                  &solvent)
      : fluctlb_solvent_new_from(builder.get(), &solvent);
  if (rc != FLUCTLB_OK) create_failed("creating the fluid");
  for (auto &w : walls_) check(fluctlb_solvent_add_wall(solvent, w.face, w.v), FACES[w.face]);
  check(fluctlb_solvent_set_integrator(solvent, FLUCTLB_VELOCITY_VERLET), "integrator");
  // The engine's warnings, one per line: each gets its own "WARNING:" line.
  const char *warn = fluctlb_solvent_warnings(solvent);
  if (!warn || !*warn || comm->me != 0) return;
  std::istringstream lines(warn);
  std::string line;
  // The body-force warning cannot know about atoms: here forces on coupled atoms held in place
  // (fix spring, fix setforce, a tethered porous medium) may balance it.
  const std::string unbounded = "force_density with no wall or solid to balance it";
  while (std::getline(lines, line)) {
    if (line.empty()) continue;
    if (line.compare(0, unbounded.size(), unbounded) == 0)
      line = "force_density with no wall or solid to balance it accelerates the fluid without "
             "bound unless forces on the coupled atoms balance it (atoms held in place, e.g. by "
             "fix spring or fix setforce); otherwise the run stops when the flow reaches Mach 1";
    error->warning(FLERR, "Fix lb/fluct: {}", line);
  }
}

// The engine refused the parameters. It names kT in the consistent units it got (kT/mvv2e):
// say the value as written, with the unit style's energy unit and what a temperature means.
void FixLbFluct::create_failed(const char *what)
{
  std::string msg = fluctlb_last_error(nullptr);
  const std::string key = "invalid parameter kT = ";
  size_t colon = msg.find(": ", key.size());
  if (msg.compare(0, key.size(), key) == 0 && colon != std::string::npos) {
    std::string unit = energy_unit(update->unit_style);
    double t = std::strtod(kt_arg.c_str(), nullptr);
    msg = fmt::format("invalid parameter kT = {} (units {}: an energy in {}; the fluid got "
                      "kT/mvv2e = {} in mass*length^2/time^2){}",
                      kt_arg, update->unit_style, unit, msg.substr(key.size(), colon - key.size()),
                      msg.substr(colon));
    if (std::strcmp(update->unit_style, "lj") != 0 && t > 0)
      msg += fmt::format(". kT is an energy, not a temperature: for T = {} K use kT = {:.6g} "
                         "(T * {} {}/K)",
                         kt_arg, t * force->boltz, force->boltz, unit);
  }
  error->all(FLERR, "Fix lb/fluct ({}): {}", what, msg);
}

// What the grid made at creation cannot follow: a triclinic, 2d or shrink-wrapped box (here and
// in init(), since change_box can switch them between runs).
void FixLbFluct::check_box()
{
  if (domain->dimension == 2)
    error->all(FLERR,
               "Fix lb/fluct needs a 3d simulation (dimension 3), got dimension 2: the D3Q19 "
               "fluid is three-dimensional");
  if (domain->triclinic)
    error->all(FLERR,
               "Fix lb/fluct needs an orthogonal box, got a triclinic one (xy {} xz {} yz {}): "
               "the fluid grid is rectangular",
               domain->xy, domain->xz, domain->yz);
  const char *code = "pfsm";
  for (int a = 0; a < 3; a++)
    for (int side = 0; side < 2; side++)
      if (domain->boundary[a][side] >= 2)
        error->all(FLERR,
                   "Fix lb/fluct: boundary {} {} is shrink-wrapped ('{}'): the fluid grid is made "
                   "once from the box; use p (periodic) or f (fixed, with a fluid wall)",
                   "xyz"[a], side ? "hi" : "lo", code[domain->boundary[a][side]]);
}

FixLbFluct::~FixLbFluct()
{
  if (!id_temp.empty() && modify->get_compute_by_id(id_temp)) modify->delete_compute(id_temp);
  fluctlb_solvent_free(solvent);
  if (lbcomm != MPI_COMM_NULL) MPI_Comm_free(&lbcomm);
  if (out) std::fclose(out);
}

int FixLbFluct::setmask()
{
  return PRE_FORCE | POST_FORCE | END_OF_STEP;
}

void FixLbFluct::check(int status, const char *what)
{
  if (status != FLUCTLB_OK)
    error->all(FLERR, "Fix lb/fluct ({}): {}", what, fluctlb_last_error(solvent));
}

void FixLbFluct::init()
{
  temperature = modify->get_compute_by_id(id_temp);
  if (!temperature)
    error->all(FLERR, "Fix lb/fluct: its temperature compute {} was deleted", id_temp);
  if (std::strcmp(update->integrate_style, "verlet") != 0)
    error->all(FLERR, "Fix lb/fluct needs run_style verlet (got {})", update->integrate_style);
  // One fluid per simulation: a second fix lb/fluct would be a second solvent in the same box
  // (atoms in both groups thermostatted twice, the two groups not seeing each other's flow).
  for (auto &f : modify->get_fix_by_style("^lb/fluct$"))
    if (f != this)
      error->all(FLERR,
                 "Fix lb/fluct: fixes {} and {} are both lb/fluct; use one fix lb/fluct (one "
                 "fluid) with a group holding every atom to couple",
                 id, f->id);
  check_box();
  check_split("before this run");
  check_masses();
  set_threads();
  // The coupling's energy goes into pe (fix_modify energy yes) or into ecouple, never both.
  ecouple_flag = thermo_energy ? 0 : 1;
  // The grid is made once from the box: refuse fixes that change it during the run ...
  for (auto &f : modify->get_fix_list())
    if (f->box_change & ~BOX_CHANGE_DOMAIN)
      error->all(FLERR,
                 "Fix lb/fluct cannot be used with fix {} (style {}), which changes the box "
                 "size or shape: the fluid grid is made once from the box",
                 f->id, f->style);
  if (domain->box_change_size || domain->box_change_shape || domain->deform_flag)
    error->all(FLERR,
               "Fix lb/fluct cannot be used while the box changes size or shape: the fluid "
               "grid is made once from the box");
  // ... and a box changed between runs (change_box).
  bool same = true;
  for (int a = 0; a < 3; a++)
    same = same && domain->boxlo[a] == box_lo[a] && domain->boxhi[a] == box_hi[a];
  if (!same)
    error->all(FLERR,
               "Fix lb/fluct: the box changed from ({} {} {})-({} {} {}) when the fluid was "
               "made to ({} {} {})-({} {} {}); the fluid grid cannot follow: unfix and define "
               "the fix again for a new fluid",
               box_lo[0], box_lo[1], box_lo[2], box_hi[0], box_hi[1], box_hi[2], domain->boxlo[0],
               domain->boxlo[1], domain->boxlo[2], domain->boxhi[0], domain->boxhi[1],
               domain->boxhi[2]);
  if (update->dt == dt) return;
  // A `timestep` command after the fix: rebuild the fluid before the first step.
  uint64_t next_step = 0;
  check(fluctlb_solvent_steps(solvent, nullptr, nullptr, &next_step), "init");
  if (next_step > 0)
    error->all(FLERR,
               "Fix lb/fluct: the timestep changed from {} to {} after the fluid started; "
               "tau/dt is fixed once the run has begun",
               dt, update->dt);
  dt = update->dt;
  set("dt", g17(dt));
  create();
}

// friction*dt/m < 2 for every coupled atom, else its velocity update is unstable (the engine's
// check, fluctlb_velocity_update_ratio): per type with per-type masses, per atom with per-atom
// masses.
void FixLbFluct::check_masses()
{
  double dt = update->dt;
  int *mask = atom->mask, *type = atom->type;
  std::vector<char> seen(atom->ntypes + 1, 0);
  for (int i = 0; i < atom->nlocal; i++) {
    if (!(mask[i] & groupbit)) continue;
    int t = type[i];
    double g = per_type ? type_friction[t] : friction;
    double m = atom->rmass ? atom->rmass[i] : atom->mass[t];
    if (!atom->rmass && seen[t]) continue;
    seen[t] = 1;
    double r = 0.0;
    if (fluctlb_velocity_update_ratio(g, dt, m, &r) != FLUCTLB_OK) {
      std::string who = atom->rmass
          ? fmt::format("atom {} (type {}, per-atom mass {})", (long long) atom->tag[i], t, m)
          : fmt::format("atom type {} (mass {})", t, m);
      error->one(FLERR,
                 "Fix lb/fluct: {} has friction*dt/mass = {} * {} / {} = {:.4g}, must be below "
                 "2: its velocity update is unstable (lost atoms or a supersonic flow a few "
                 "steps later); use a larger mass, a smaller friction or a smaller timestep",
                 who, g, dt, m, r);
    }
  }
}

// LAMMPS's thread count may change between runs (package omp N): follow it unless `threads N`.
void FixLbFluct::set_threads()
{
  if (threads_given) return;
  uint32_t want = (uint32_t) std::max(comm->nthreads, 1);
  if (want == threads_now) return;
  check(fluctlb_solvent_set_threads(solvent, want), "threads");
  threads_now = want;
  if (comm->me == 0)
    utils::logmesg(lmp,
                   "Fix lb/fluct: the fluid runs on {} thread(s) (LAMMPS's OpenMP threads "
                   "per rank)\n",
                   want);
}

// Many atoms sharing a node: each may pass Γτ/(ρa³) < 2 while the node's load
// Σ_i w_i Γ_i τ/(ρa³) (which bounds the coupling's relaxation rate per LB step) exceeds it.
void FixLbFluct::check_node_load()
{
  double load = 0.0;
  uint64_t node[3] = {0, 0, 0}, count = 0;
  check(fluctlb_solvent_node_load(solvent, ids.size(), xs.data(), per_type ? fr.data() : nullptr,
                                  &load, node, &count),
        "setup");
  const double warn_at = count > 1 ? LOAD_WARN_SHARED : LOAD_WARN;
  if (load <= warn_at) return;
  double at[3];
  for (int a = 0; a < 3; a++) at[a] = domain->boxlo[a] + (node[a] + 0.5) * agrid;
  std::string where =
      fmt::format("{} coupled atoms share the fluid node ({} {} {}) at ({} {} {}): their load "
                  "sum_i w_i*friction_i*tau/(density*agrid^3) = {:.3g} (w_i: trilinear weights)",
                  count, node[0], node[1], node[2], at[0], at[1], at[2], load);
  if (load > LOAD_REFUSE)
    error->all(FLERR,
               "Fix lb/fluct: {} > {}: the explicit coupling is unstable there (the run blows "
               "up); use a smaller friction or tau, a smaller agrid, or fewer atoms per node",
               where, LOAD_REFUSE);
  // Measured (README): heavy atoms on one node blow up from 1.8 at Boltzmann number 0.09
  // (density dips raise the load per node mass), from 1.95 at 0.017.
  if (!load_warned && comm->me == 0)
    error->warning(FLERR,
                   "Fix lb/fluct: {} > {}: temperatures near that node will deviate "
                   "from kT{}{}",
                   where, warn_at,
                   count > 1 ? " (a body coupled this densely, e.g. a raspberry colloid, runs "
                               "cold: measured -2 to -3 % at a load of 0.15, -7 % at 1.2; "
                               "README, \"Dense raspberries\")"
                             : "",
                   load > 1.5 ? ", and it is close to the stability limit 2, which thermal "
                                "density fluctuations lower (may blow up)"
                              : "");
  load_warned = true;
}

// Local atoms of the group: positions relative to the box corner, velocities, ids (tag - 1, so
// the atom with tag 1 draws the noise of the native MD's particle 0).
void FixLbFluct::gather()
{
  double **x = atom->x, **v = atom->v;
  int *mask = atom->mask;
  tagint *tag = atom->tag;
  int nlocal = atom->nlocal;
  xs.clear();
  vs.clear();
  ids.clear();
  fr.clear();
  for (int i = 0; i < nlocal; i++) {
    if (!(mask[i] & groupbit)) continue;
    for (int a = 0; a < 3; a++) {
      xs.push_back(x[i][a] - domain->boxlo[a]);
      vs.push_back(v[i][a]);
    }
    ids.push_back((uint64_t) (tag[i] - 1));    // noise key: tag - 1 (tags start at 1)
    if (per_type) fr.push_back(type_friction[atom->type[i]]);
  }
  fs.assign(xs.size(), 0.0);
}

void FixLbFluct::add_forces()
{
  double **f = atom->f;
  int *mask = atom->mask;
  int nlocal = atom->nlocal;
  size_t k = 0;
  for (int i = 0; i < nlocal; i++) {
    if (!(mask[i] & groupbit)) continue;
    for (int a = 0; a < 3; a++) f[i][a] += fs[3 * k + a] / ftm2v;
    k++;
  }
}

// At the start of every run the forces are recomputed from scratch: hand back the coupling
// forces of the last step (zero before the first), which velocity Verlet still owes a half kick.
// Done in setup_pre_force (after LAMMPS clears the forces, before pair styles and other fixes'
// setup), so fixes that sum atom forces in their setup (fix rigid) see them whatever the order.
void FixLbFluct::setup_pre_force(int /*vflag*/)
{
  gather();
  if (atom->tag_enable == 0) error->all(FLERR, "Fix lb/fluct needs atom IDs (atom_modify id yes)");
  check_node_load();
  check(fluctlb_solvent_last_forces(solvent, ids.size(), ids.data(), fs.data()), "setup");
  add_forces();
}

void FixLbFluct::post_force(int /*vflag*/)
{
  check_split("during the run");
  gather();
  vector_step = -1;
  check(fluctlb_solvent_next_forces(solvent, ids.size(), xs.data(), vs.data(), ids.data(),
                                    per_type ? fr.data() : nullptr, fs.data()),
        "post_force");
  add_forces();
}

// fluid thermal kT (ghost modes: a mean or laminar flow is not heat), fluid momentum (3), fluid
// + all atoms momentum (3), fluid mass; in the unit style's units.
void FixLbFluct::observables(double *v8)
{
  double **v = atom->v;
  int nlocal = atom->nlocal;
  ms.resize(nlocal);
  vs.resize(3 * (size_t) nlocal);
  for (int i = 0; i < nlocal; i++) {
    ms[i] = atom->rmass ? atom->rmass[i] : atom->mass[atom->type[i]];
    for (int a = 0; a < 3; a++) vs[3 * i + a] = v[i][a];
  }
  double kt = 0.0;
  check(fluctlb_solvent_observables(solvent, v8 + 1, nullptr, nullptr, nullptr), "observables");
  // The engine adds the half kick velocity Verlet still owes (the step is for leapfrog hosts).
  check(fluctlb_solvent_total_momentum(solvent, 0, nlocal, ms.data(), vs.data(), v8 + 4),
        "momentum");
  check(fluctlb_solvent_fluid_stats(solvent, &kt, v8 + 7), "observables");
  v8[0] = kt * mvv2e;
}

// Energy the coupling took from the atoms, as fix langevin's tally: the work Σ F·v dt with the
// full-step v (exact for the half-step kinetic energy of velocity Verlet), less half the last
// step's, so that ke + this is constant.
double FixLbFluct::compute_scalar()
{
  double mine = -(energy - 0.5 * energy_onestep * update->dt), all = mine;
  if (comm->nprocs > 1) {
    // Summed in rank order, as the engine sums: the same bits on every rank for any MPI library.
    std::vector<double> each(comm->nprocs);
    MPI_Allgather(&mine, 1, MPI_DOUBLE, each.data(), 1, MPI_DOUBLE, world);
    all = 0.0;
    for (double e : each) all += e;
  }
  return all;
}

double FixLbFluct::compute_vector(int n)
{
  if (n >= 11) {
    // f_ID[12..14]: momentum the walls took up (fluid bounce-back, coupling on wall corners).
    double p[3];
    check(fluctlb_solvent_boundary_momentum(solvent, p), "wall momentum");
    return p[n - 11];
  }
  if (n == 9) return friction_box;
  if (n == 10) return friction_g;
  if (n == 8) {
    if (!temperature) return 0.0;
    // Computes outside thermo must be told the step (LAMMPS's rule for invoked computes).
    if (temperature->invoked_scalar != update->ntimestep) return temperature->compute_scalar();
    return temperature->scalar;
  }
  if (vector_step != update->ntimestep) {
    observables(vector);
    vector_step = update->ntimestep;
  }
  return vector[n];
}

// Close the MD step (the fluid steps every tau/dt of them) before thermo output sees it.
void FixLbFluct::end_of_step()
{
  vector_step = -1;
  double **v = atom->v;
  int *mask = atom->mask;
  size_t k = 0;
  energy_onestep = 0.0;
  for (int i = 0; i < atom->nlocal && 3 * k < fs.size(); i++) {
    if (!(mask[i] & groupbit)) continue;
    for (int a = 0; a < 3; a++) energy_onestep += fs[3 * k + a] * v[i][a];
    k++;
  }
  energy_onestep *= mvv2e;
  energy += energy_onestep * update->dt;
  check(fluctlb_solvent_end_step(solvent), "end_of_step");
  if (output_every == 0 || update->ntimestep % output_every != 0) return;
  double v8[8];
  observables(v8);    // collective: every rank, rank 0 writes
  if (!out) return;
  std::fprintf(out, "%lld,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n",
               (long long) update->ntimestep, v8[0], v8[1], v8[2], v8[3], v8[4], v8[5], v8[6],
               v8[7]);
  std::fflush(out);
}

// Restart files: [u64 next step][u64 n][n bytes of engine state] (fluid populations and force
// fields, step counters, last coupling forces), so read_restart + the same fix continues the run.
// The engine's state holds its step count; the first word (the step count the fix kept before
// the engine did) is written for older readers and not read back.
// On several ranks both are collective: every rank calls the engine, rank 0 writes the bytes of
// the whole fluid (the undivided format, so any rank count reads it); LAMMPS hands every rank
// the same buffer on read.
void FixLbFluct::write_restart(FILE *fp)
{
  const uint8_t *data = nullptr;
  size_t len = 0;
  uint64_t next_step = 0;
  check(fluctlb_solvent_steps(solvent, nullptr, nullptr, &next_step), "write_restart");
  check(fluctlb_solvent_save_state(solvent, &data, &len), "write_restart");
  if (comm->me != 0) return;
  uint64_t head[2] = {next_step, (uint64_t) len};
  size_t total = sizeof head + len;
  if (total > (size_t) INT_MAX)
    error->one(FLERR, "Fix lb/fluct: fluid state of {} bytes is too large for a restart file",
               total);
  int size = (int) total;
  std::fwrite(&size, sizeof(int), 1, fp);
  std::fwrite(head, sizeof head, 1, fp);
  std::fwrite(data, 1, len, fp);
}

void FixLbFluct::restart(char *buf)
{
  uint64_t head[2];
  std::memcpy(head, buf, sizeof head);
  check(fluctlb_solvent_load_state(solvent, reinterpret_cast<const uint8_t *>(buf + sizeof head),
                                   (size_t) head[1]),
        "read_restart");
}
