// fix lb/fluct: argument parsing, unit conversion and forwarding to the fluctlb C ABI.
//
//   fix ID group lb/fluct agrid A tau T density RHO viscosity ETA kT KT friction GAMMA seed S
//       [bulk_viscosity ETAB] [ghost zero|trt] [noise gaussian|uniform]
//       [force_density FX FY FZ] [wall FACE [velocity VX VY VZ]] [friction_type T GAMMA]
//       [output N FILE] [threads N]
//
// The engine works in the consistent units of the unit style (energy = mass*length^2/time^2):
// kT is divided by mvv2e, forces are converted with ftm2v. Coupling happens in post_force with
// the half-step velocities of velocity Verlet (physics.md section 7); the engine keys each call
// by a step counter so the fluid takes momentum and steps once per MD step.

#include "fix_lb_fluct.h"

#include "atom.h"
#include "comm.h"
#include "domain.h"
#include "error.h"
#include "force.h"
#include "group.h"
#include "modify.h"
#include "update.h"

#include "fluctlb.h"

#include <cerrno>
#include <climits>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <sstream>

using namespace LAMMPS_NS;
using namespace FixConst;

static const char *FACES[6] = {"xlo", "xhi", "ylo", "yhi", "zlo", "zhi"};

FixLbFluct::FixLbFluct(LAMMPS *lmp, int narg, char **arg) : Fix(lmp, narg, arg)
{
  if (comm->nprocs > 1)
    error->all(FLERR,
               "Fix lb/fluct runs on one MPI rank only (this run has {}): the fluid is not "
               "decomposed across ranks yet; run with a single rank",
               comm->nprocs);
  check_box();
  if (update->whichflag == 2 || std::strcmp(update->integrate_style, "verlet") != 0)
    error->all(FLERR, "Fix lb/fluct needs run_style verlet (got {})", update->integrate_style);

  FluctlbParams p;
  fluctlb_params_default(&p);
  p.bulk_viscosity = NAN;

  auto number = [&](const char *kw, const char *s) {
    char *end = nullptr;
    errno = 0;
    double v = std::strtod(s, &end);
    if (end == s || *end != '\0' || errno == ERANGE)
      error->all(FLERR, "Fix lb/fluct: {} expects a number, got '{}'", kw, s);
    return v;
  };
  auto integer = [&](const char *kw, const char *s) {
    char *end = nullptr;
    errno = 0;
    long long v = std::strtoll(s, &end, 10);
    if (end == s || *end != '\0' || errno == ERANGE || v < 0)
      error->all(FLERR, "Fix lb/fluct: {} expects a whole number >= 0, got '{}'", kw, s);
    return v;
  };
  auto need = [&](int i, int n, const char *kw) {
    if (i + n >= narg)
      error->all(FLERR, "Fix lb/fluct: {} needs {} value(s)", kw, n);
  };

  double agrid = NAN;
  bool have[7] = {false, false, false, false, false, false, false};
  const char *required[7] = {"agrid", "tau", "density", "viscosity", "kT", "friction", "seed"};
  std::vector<Wall> walls;

  int i = 3;
  while (i < narg) {
    const char *kw = arg[i];
    int r = -1;
    for (int k = 0; k < 7; k++)
      if (std::strcmp(kw, required[k]) == 0) r = k;
    if (r >= 0) {
      need(i, 1, kw);
      const char *s = arg[i + 1];
      switch (r) {
        case 0: agrid = number(kw, s); break;
        case 1: tau = number(kw, s); break;
        case 2: p.density = number(kw, s); break;
        case 3: p.viscosity = number(kw, s); break;
        case 4: p.kt = number(kw, s); break;
        case 5: p.friction = number(kw, s); break;
        case 6: p.seed = (uint64_t) integer(kw, s); break;
      }
      have[r] = true;
      i += 2;
    } else if (std::strcmp(kw, "bulk_viscosity") == 0) {
      need(i, 1, kw);
      p.bulk_viscosity = number(kw, arg[i + 1]);
      i += 2;
    } else if (std::strcmp(kw, "ghost") == 0) {
      need(i, 1, kw);
      if (std::strcmp(arg[i + 1], "zero") == 0) p.ghost = 0;
      else if (std::strcmp(arg[i + 1], "trt") == 0) p.ghost = 1;
      else error->all(FLERR, "Fix lb/fluct: ghost must be zero or trt, got '{}'", arg[i + 1]);
      i += 2;
    } else if (std::strcmp(kw, "noise") == 0) {
      need(i, 1, kw);
      if (std::strcmp(arg[i + 1], "gaussian") == 0) p.noise = 0;
      else if (std::strcmp(arg[i + 1], "uniform") == 0) p.noise = 1;
      else
        error->all(FLERR, "Fix lb/fluct: noise must be gaussian or uniform, got '{}'",
                   arg[i + 1]);
      i += 2;
    } else if (std::strcmp(kw, "force_density") == 0) {
      need(i, 3, kw);
      for (int a = 0; a < 3; a++) p.force_density[a] = number(kw, arg[i + 1 + a]);
      i += 4;
    } else if (std::strcmp(kw, "wall") == 0) {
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
          error->all(FLERR, "Fix lb/fluct: wall {} given twice: give each face once", FACES[w.face]);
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
        error->all(FLERR, "Fix lb/fluct: friction_type type must be 1..{}, got '{}'",
                   atom->ntypes, arg[i + 1]);
      type_friction.resize(atom->ntypes + 1, 0.0);
      type_friction[t] = number(kw, arg[i + 2]);
      if (type_friction[t] == 0.0)
        error->all(FLERR, "Fix lb/fluct: friction_type {} must be > 0, got 0", t);
      per_type = true;
      i += 3;
    } else if (std::strcmp(kw, "threads") == 0) {
      need(i, 1, kw);
      p.threads = (uint32_t) integer(kw, arg[i + 1]);
      i += 2;
    } else {
      error->all(FLERR, "Fix lb/fluct: unknown keyword '{}'", kw);
    }
  }
  for (int k = 0; k < 7; k++)
    if (!have[k]) error->all(FLERR, "Fix lb/fluct: missing required keyword {}", required[k]);

  // The grid follows from the box: a whole number of nodes along each axis (checked by the
  // engine).
  check(fluctlb_grid_shape(domain->prd, agrid, p.shape), "box");
  // Walls go with non-periodic boundaries and vice versa.
  bool wall_axis[3] = {false, false, false};
  for (auto &w : walls) wall_axis[w.face / 2] = true;
  for (int a = 0; a < 3; a++) {
    if (wall_axis[a] && domain->periodicity[a])
      error->all(FLERR, "Fix lb/fluct: a wall along {} needs a non-periodic {} boundary",
                 "xyz"[a], "xyz"[a]);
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

  mvv2e = force->mvv2e;
  ftm2v = force->ftm2v;
  p.agrid = agrid;
  p.tau = tau;
  p.dt = update->dt;
  p.kt = p.kt / mvv2e;
  for (int a = 0; a < 3; a++) p.force_density[a] *= ftm2v;

  // Per-type friction: unset types take the global value; index 0 holds the global one, so the
  // engine's check below names friction[T] for type T.
  if (per_type) {
    type_friction[0] = p.friction;
    for (size_t t = 1; t < type_friction.size(); t++)
      if (type_friction[t] == 0.0) type_friction[t] = p.friction;
  }

  params = p;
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
    std::fprintf(out, "step,fluid_kT,fluid_px,fluid_py,fluid_pz,total_px,total_py,total_pz\n");
  }

  restart_global = 1;
  vector_flag = 1;
  size_vector = 7;
  global_freq = 1;
  extvector = 0;
  nevery = 1;
}

// (Re)create the engine from params and walls_; all parameter checks happen in the engine.
void FixLbFluct::create()
{
  fluctlb_solvent_free(solvent);
  solvent = nullptr;
  check(fluctlb_solvent_new(&params, &solvent), "creating the fluid");
  for (auto &w : walls_) check(fluctlb_solvent_add_wall(solvent, w.face, w.v), FACES[w.face]);
  // The engine's warnings, one per line: each gets its own "WARNING:" line.
  const char *warn = fluctlb_solvent_warnings(solvent);
  if (!warn || !*warn || comm->me != 0) return;
  std::istringstream lines(warn);
  std::string line;
  while (std::getline(lines, line))
    if (!line.empty()) error->warning(FLERR, "Fix lb/fluct: {}", line);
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
  fluctlb_solvent_free(solvent);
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
               box_lo[0], box_lo[1], box_lo[2], box_hi[0], box_hi[1], box_hi[2],
               domain->boxlo[0], domain->boxlo[1], domain->boxlo[2], domain->boxhi[0],
               domain->boxhi[1], domain->boxhi[2]);
  if (update->dt == params.dt) return;
  // A `timestep` command after the fix: rebuild the fluid before the first step.
  if (host_step > 0)
    error->all(FLERR,
               "Fix lb/fluct: the timestep changed from {} to {} after the fluid started; "
               "tau/dt is fixed once the run has begun",
               params.dt, update->dt);
  params.dt = update->dt;
  create();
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
  check(fluctlb_solvent_last_forces(solvent, ids.size(), ids.data(), fs.data()),
        "setup");
  add_forces();
}

void FixLbFluct::post_force(int /*vflag*/)
{
  gather();
  vector_step = -1;
  check(fluctlb_solvent_forces(solvent, host_step, ids.size(), xs.data(), vs.data(),
                               ids.data(), per_type ? fr.data() : nullptr, fs.data()),
        "post_force");
  host_step++;
  add_forces();
}

// fluid kT, fluid momentum (3), fluid + all atoms momentum (3); energy and momentum in the
// unit style's units.
void FixLbFluct::observables(double *v7)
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
  check(fluctlb_solvent_observables(solvent, v7 + 1, &kt, nullptr, nullptr), "observables");
  check(fluctlb_solvent_total_momentum(solvent, nlocal, ms.data(), vs.data(), 1, v7 + 4),
        "momentum");
  v7[0] = kt * mvv2e;
}

double FixLbFluct::compute_vector(int n)
{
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
  check(fluctlb_solvent_end_step(solvent), "end_of_step");
  if (!out || update->ntimestep % output_every != 0) return;
  double v7[7];
  observables(v7);
  std::fprintf(out, "%lld,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n",
               (long long) update->ntimestep, v7[0], v7[1], v7[2], v7[3], v7[4], v7[5], v7[6]);
  std::fflush(out);
}

// Restart files: [u64 host step][u64 n][n bytes of engine state] (fluid populations and force
// fields, step counters, last coupling forces), so read_restart + the same fix continues the run.
void FixLbFluct::write_restart(FILE *fp)
{
  const uint8_t *data = nullptr;
  size_t len = 0;
  check(fluctlb_solvent_save_state(solvent, &data, &len), "write_restart");
  if (comm->me != 0) return;
  uint64_t head[2] = {host_step, (uint64_t) len};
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
  host_step = head[0];
}
