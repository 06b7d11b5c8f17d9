// The compiled half of fluctlb.openmm.LBForce: an OpenMM Force whose CustomCPPForceImpl reads
// positions, the leapfrog velocities v(n-1/2) and the step count from the Context and drives
// the engine through its C ABI, include/fluctlb.h, as the LAMMPS fix does (and as
// openmm-plumed drives PLUMED through PLUMED's C API). No physics here: gather, forward,
// scatter, and OpenMM-side checks (integrator, other forces, box, masses, time step, the
// on/off global parameter). The engine counts the steps and keeps the momentum books for the
// leapfrog integrator it is told.
//
// The C symbols are those of the fluctlb Python extension already loaded by `import fluctlb`
// (fluctlb_openmm_init resolves them there with dlopen(RTLD_NOLOAD) + dlsym): one engine in
// the process, so force.fluid in Python is the very fluid the force steps. Linking the static
// engine in would make a second copy whose objects the Python module could not share.
//
// A force holds its parameters (OpenMM units: nm, ps, amu, kJ/mol) and makes a fresh solvent
// for each Context (fluctlb_solvent_new, the grid from the box). XmlSerializer writes the
// parameters, so a deserialized copy has its own, fresh fluid.

#include "openmm/AndersenThermostat.h"
#include "openmm/CMMotionRemover.h"
#include "openmm/Force.h"
#include "openmm/MonteCarloAnisotropicBarostat.h"
#include "openmm/MonteCarloBarostat.h"
#include "openmm/MonteCarloFlexibleBarostat.h"
#include "openmm/MonteCarloMembraneBarostat.h"
#include "openmm/OpenMMException.h"
#include "openmm/System.h"
#include "openmm/VerletIntegrator.h"
#include "openmm/internal/ContextImpl.h"
#include "openmm/internal/CustomCPPForceImpl.h"
#include "openmm/serialization/SerializationNode.h"
#include "openmm/serialization/SerializationProxy.h"

#include "fluctlb.h"

#include <dlfcn.h>

#include <algorithm>
#include <atomic>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <map>
#include <string>
#include <vector>

using namespace OpenMM;

namespace {

// Global parameter switching the coupling off (0) or on (1, default), as openmm-torch does;
// fluctlb.openmm sets it to 0 during LocalEnergyMinimizer.minimize.
const char *const ENABLED = "fluctlb_lbforce_enabled";

// The engine's C ABI, resolved once from the loaded extension (types from fluctlb.h).
struct Engine {
  decltype(&fluctlb_params_default) params_default = nullptr;
  decltype(&fluctlb_solvent_new) solvent_new = nullptr;
  decltype(&fluctlb_solvent_free) solvent_free = nullptr;
  decltype(&fluctlb_last_error) last_error = nullptr;
  decltype(&fluctlb_grid_shape) grid_shape = nullptr;
  decltype(&fluctlb_solvent_set_integrator) set_integrator = nullptr;
  decltype(&fluctlb_solvent_forces) forces = nullptr;
  decltype(&fluctlb_solvent_steps) steps = nullptr;
  decltype(&fluctlb_velocity_update_ratio) velocity_update_ratio = nullptr;
  bool ready = false;
};
Engine engine;

Engine &api()
{
  if (!engine.ready)
    throw OpenMMException("LBForce: the fluctlb engine is not loaded (import fluctlb.openmm)");
  return engine;
}

// Shortest text that reads back as x (as the engine prints numbers).
std::string num(double x)
{
  char buf[64];
  auto r = std::to_chars(buf, buf + sizeof buf, x);
  return std::string(buf, r.ptr);
}

std::string fixed3(double x)
{
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.3f", x);
  return buf;
}

std::string triple(const double *v)
{
  return "[" + num(v[0]) + ", " + num(v[1]) + ", " + num(v[2]) + "]";
}

// The parameters of a force, in OpenMM's (consistent MD) units.
struct Spec {
  FluctlbParams params{};    // shape and dt are set per Context
  bool allowDefaultBox = false;
  bool all = true;                 // couple every particle (else `particles`)
  std::vector<int> particles;      // System indices
  std::vector<double> friction;    // per coupled particle (empty: params.friction)
  std::string json;                // what fluctlb.openmm shows as LBForce.spec
};

// The solvent of the Context a force drives (at most one at a time).
struct Attachment {
  FluctlbSolvent *solvent = nullptr;
  FluctlbParams params{};
  uint64_t serial = 0;
};

std::atomic<uint64_t> serials{0};

class LBForce : public Force {
 public:
  explicit LBForce(Spec spec) : spec(std::move(spec)) {}
  ~LBForce() override { detach(); }
  bool usesPeriodicBoundaryConditions() const override { return true; }
  const Spec &getSpec() const { return spec; }
  const Attachment &attachment() const { return att; }

  // A fresh solvent with `p` (the grid and time step of a Context): the force's current one.
  void attach(const FluctlbParams &p) const
  {
    Engine &e = api();
    FluctlbSolvent *h = nullptr;
    if (e.solvent_new(&p, &h) != FLUCTLB_OK)
      throw OpenMMException(std::string("LBForce: ") + e.last_error(nullptr));
    if (e.set_integrator(h, FLUCTLB_LEAPFROG) != FLUCTLB_OK) {
      std::string msg = e.last_error(h);
      e.solvent_free(h);
      throw OpenMMException("LBForce: " + msg);
    }
    detach();
    att.solvent = h;
    att.params = p;
    att.serial = ++serials;
  }
  void detach() const
  {
    if (att.solvent != nullptr && engine.ready) engine.solvent_free(att.solvent);
    att.solvent = nullptr;
  }
  bool attached() const { return att.solvent != nullptr; }

 protected:
  ForceImpl *createImpl() const override;

 private:
  Spec spec;
  mutable Attachment att;
};

bool isLBForce(const Force &f)
{
  return dynamic_cast<const LBForce *>(&f) != nullptr;
}

class LBForceImpl : public CustomCPPForceImpl {
 public:
  explicit LBForceImpl(const LBForce &owner) : CustomCPPForceImpl(owner), owner(owner) {}
  ~LBForceImpl() override
  {
    if (mine) owner.detach();
  }
  const LBForce &getOwner() const override { return owner; }
  std::map<std::string, double> getDefaultParameters() override { return {{ENABLED, 1.0}}; }

  void initialize(ContextImpl &context) override
  {
    CustomCPPForceImpl::initialize(context);
    const Integrator &integ = context.getIntegrator();
    auto *verlet = dynamic_cast<const VerletIntegrator *>(&integ);
    if (verlet == nullptr)
      throw OpenMMException(
          "LBForce needs openmm.VerletIntegrator (leapfrog, whose velocities v(n-1/2) the "
          "coupling uses); the LB fluid is the thermostat, so no Langevin integrator");
    const System &system = context.getSystem();
    int lbforces = 0;
    for (int i = 0; i < system.getNumForces(); i++) {
      const Force &f = system.getForce(i);
      const std::string at = " (force " + std::to_string(i) + ")";
      if (dynamic_cast<const MonteCarloBarostat *>(&f) ||
          dynamic_cast<const MonteCarloAnisotropicBarostat *>(&f) ||
          dynamic_cast<const MonteCarloFlexibleBarostat *>(&f) ||
          dynamic_cast<const MonteCarloMembraneBarostat *>(&f))
        throw OpenMMException("LBForce cannot be combined with a barostat: the lattice Boltzmann "
                              "grid needs a fixed box" +
                              at);
      if (dynamic_cast<const CMMotionRemover *>(&f))
        throw OpenMMException(
            "LBForce cannot be combined with a CMMotionRemover: removing the particles' "
            "centre-of-mass motion takes momentum out of fluid + particles, whose sum the "
            "coupling conserves (the chain stops diffusing); build the System with "
            "ForceField.createSystem(..., removeCMMotion=False) or remove the force" +
            at);
      if (dynamic_cast<const AndersenThermostat *>(&f))
        throw OpenMMException(
            "LBForce cannot be combined with an AndersenThermostat: the LB fluid is the "
            "thermostat, and velocity resampling destroys the momentum it carries" +
            at);
      if (isLBForce(f)) lbforces++;
    }
    if (lbforces > 1)
      throw OpenMMException("LBForce: the System has " + std::to_string(lbforces) +
                            " LBForces; one fluid per System (use particles= and "
                            "particle_friction= of one LBForce for several groups)");
    if (owner.attached())
      throw OpenMMException("LBForce: invalid parameter LBForce = already in a Context: one "
                            "LBForce drives one Context at a time; delete the other Context "
                            "first");
    const Spec &spec = owner.getSpec();
    dt = verlet->getStepSize();
    double box[3];
    boxLengths(context, box);
    if (box[0] == 2.0 && box[1] == 2.0 && box[2] == 2.0 && !spec.allowDefaultBox)
      throw OpenMMException(
          "LBForce: invalid parameter periodic box = [2.0, 2.0, 2.0] nm: is OpenMM's default "
          "box (no periodic box set?): set the box the fluid fills with "
          "System.setDefaultPeriodicBoxVectors (or the Topology's box before createSystem), or "
          "pass allow_default_box=True for a 2 nm box on purpose");
    checkParticles(system);
    FluctlbParams p = spec.params;
    Engine &e = api();
    if (e.grid_shape(box, p.agrid, p.shape) != FLUCTLB_OK)
      throw OpenMMException(std::string("LBForce: ") + e.last_error(nullptr));
    p.dt = dt;
    owner.attach(p);
    mine = true;
    n = system.getNumParticles();
    if (spec.all) {
      ids.resize(n);
      for (int i = 0; i < n; i++) ids[i] = (uint64_t) i;
    } else {
      ids.assign(spec.particles.begin(), spec.particles.end());
      xs.resize(3 * ids.size());
      vs.resize(3 * ids.size());
      fs.resize(3 * ids.size());
    }
  }

  double computeForce(ContextImpl &context, const std::vector<Vec3> &positions,
                      std::vector<Vec3> &forces) override
  {
    // Vec3 is three contiguous doubles: the arrays go to the engine as they are.
    static_assert(sizeof(Vec3) == 3 * sizeof(double), "Vec3 layout");
    double now = dynamic_cast<const VerletIntegrator &>(context.getIntegrator()).getStepSize();
    if (now != dt)
      throw OpenMMException(
          "LBForce: the integrator's step size changed from " + num(dt) + " to " + num(now) +
          " ps after the Context was made; the fluid steps every tau/dt MD steps with the "
          "coupling's dt, so a new step size would change the temperature. Keep it, or "
          "make a new Context (Simulation) for the new step size");
    if (context.getParameter(ENABLED) == 0.0) {
      std::fill(forces.begin(), forces.end(), Vec3());
      return 0.0;
    }
    const Attachment &a = owner.attachment();
    if (a.solvent == nullptr) throw OpenMMException("LBForce: not in a Context");
    double box[3];
    boxLengths(context, box);
    checkBox(a.params, box);
    uint64_t step = (uint64_t) context.getStepCount();
    checkStep(a.solvent, step);
    context.getVelocities(velocities);
    const Spec &spec = owner.getSpec();
    const double *friction = spec.friction.empty() ? nullptr : spec.friction.data();
    Engine &e = api();
    int rc;
    if (spec.all) {
      rc = e.forces(a.solvent, step, positions.size(),
                    reinterpret_cast<const double *>(positions.data()),
                    reinterpret_cast<const double *>(velocities.data()), ids.data(), friction,
                    reinterpret_cast<double *>(forces.data()));
    } else {
      // A selection: gather it, compute, scatter (zero for the others).
      for (size_t k = 0; k < ids.size(); k++)
        for (int d = 0; d < 3; d++) {
          xs[3 * k + d] = positions[ids[k]][d];
          vs[3 * k + d] = velocities[ids[k]][d];
        }
      rc = e.forces(a.solvent, step, ids.size(), xs.data(), vs.data(), ids.data(), friction,
                    fs.data());
      if (rc == FLUCTLB_OK) {
        std::fill(forces.begin(), forces.end(), Vec3());
        for (size_t k = 0; k < ids.size(); k++)
          forces[ids[k]] = Vec3(fs[3 * k], fs[3 * k + 1], fs[3 * k + 2]);
      }
    }
    if (rc != FLUCTLB_OK) throw OpenMMException(std::string("LBForce: ") + e.last_error(a.solvent));
    return 0.0;
  }

 private:
  const LBForce &owner;
  bool mine = false;
  double dt = 0.0;
  int n = 0;
  std::vector<Vec3> velocities;
  std::vector<uint64_t> ids;
  std::vector<double> xs, vs, fs;

  static void boxLengths(ContextImpl &context, double *box)
  {
    Vec3 a, b, c;
    context.getPeriodicBoxVectors(a, b, c);
    if (a[1] != 0 || a[2] != 0 || b[0] != 0 || b[2] != 0 || c[0] != 0 || c[1] != 0)
      throw OpenMMException("LBForce needs a rectangular periodic box");
    box[0] = a[0];
    box[1] = b[1];
    box[2] = c[2];
  }

  // The box must stay the fluid's (no barostat, no setPeriodicBoxVectors).
  static void checkBox(const FluctlbParams &p, const double *box)
  {
    double want[3];
    for (int d = 0; d < 3; d++) want[d] = (double) p.shape[d] * p.agrid;
    for (int d = 0; d < 3; d++)
      if (std::fabs(box[d] - want[d]) > 1e-9 * want[d])
        throw OpenMMException("LBForce: invalid parameter periodic box = " + triple(box) +
                              ": must be the fluid's shape x agrid = " + triple(want) +
                              " (a rectangular box, fixed: no barostat)");
  }

  // The engine repeats the last step or goes on to the next; say what to do after a jump.
  static void checkStep(FluctlbSolvent *h, uint64_t step)
  {
    int32_t has = 0;
    uint64_t last = 0, next = 0;
    Engine &e = api();
    if (e.steps(h, &has, &last, &next) != FLUCTLB_OK)
      throw OpenMMException(std::string("LBForce: ") + e.last_error(h));
    if (!has || step == last || step == next) return;
    const std::string s = std::to_string(step);
    throw OpenMMException(
        "LBForce: invalid parameter OpenMM step = " + s + ": the fluid is at step " +
        std::to_string(last) + " and can only repeat it or go on to " + std::to_string(next) +
        ": the step count jumped (Simulation.currentStep, setStepCount, loadCheckpoint or "
        "loadState?). After loading an earlier state, load the fluid saved with it: "
        "force.load_state(path) (LBCheckpointReporter writes both); for a fresh fluid: "
        "force.reset(); to go on with this fluid from step " +
        s + " (a renumbered run): force.continue_at(" + s + ")");
  }

  // Indices and the stability of the particle update (the native MD's check), now that the
  // masses and dt are known.
  void checkParticles(const System &system) const
  {
    const Spec &spec = owner.getSpec();
    int count = system.getNumParticles();
    for (int i : spec.particles)
      if (i < 0 || i >= count)
        throw OpenMMException("LBForce: invalid parameter particles = " + std::to_string(i) +
                              ": must be indices below the System's " + std::to_string(count) +
                              " particles");
    size_t coupled = spec.all ? (size_t) count : spec.particles.size();
    for (size_t j = 0; j < coupled; j++) {
      int i = spec.all ? (int) j : spec.particles[j];
      double g = spec.friction.empty() ? spec.params.friction : spec.friction[j];
      double m = system.getParticleMass(i);
      const std::string who = "LBForce: invalid parameter mass of particle " + std::to_string(i);
      if (m <= 0.0)
        throw OpenMMException(who + " = " + num(m) +
                              ": must be > 0 to couple it (a massless particle does not move: "
                              "leave it out with particles=)");
      double r = 0.0;
      if (api().velocity_update_ratio(g, dt, m, &r) != FLUCTLB_OK)
        throw OpenMMException(who + " = " + num(m) + " amu: friction*dt/mass = " + num(g) + "*" +
                              num(dt) + "/" + num(m) + " = " + fixed3(r) +
                              " must be below 2 (the particle update is unstable): a heavier "
                              "particle, a smaller friction or dt, or leave it out with "
                              "particles=");
    }
  }
};

ForceImpl *LBForce::createImpl() const
{
  return new LBForceImpl(*this);
}

// Version 3: the parameters as typed properties (version 2 held a JSON spec for callbacks into
// Python, version 1 a process-local key).
class LBForceProxy : public SerializationProxy {
 public:
  LBForceProxy() : SerializationProxy("FluctlbLBForce") {}
  void serialize(const void *object, SerializationNode &node) const override
  {
    const LBForce &f = *reinterpret_cast<const LBForce *>(object);
    const Spec &s = f.getSpec();
    const FluctlbParams &p = s.params;
    node.setIntProperty("version", 3);
    node.setStringProperty("spec", s.json);
    node.setIntProperty("forceGroup", f.getForceGroup());
    node.setStringProperty("name", f.getName());
    node.setDoubleProperty("agrid", p.agrid);
    node.setDoubleProperty("tau", p.tau);
    node.setDoubleProperty("density", p.density);
    node.setDoubleProperty("viscosity", p.viscosity);
    node.setBoolProperty("has_bulk_viscosity", !std::isnan(p.bulk_viscosity));
    node.setDoubleProperty("bulk_viscosity", std::isnan(p.bulk_viscosity) ? 0.0 : p.bulk_viscosity);
    node.setDoubleProperty("kt", p.kt);
    node.setStringProperty("seed", std::to_string(p.seed));
    node.setDoubleProperty("fx", p.force_density[0]);
    node.setDoubleProperty("fy", p.force_density[1]);
    node.setDoubleProperty("fz", p.force_density[2]);
    node.setIntProperty("ghost", p.ghost);
    node.setIntProperty("noise", p.noise);
    node.setIntProperty("precision", p.precision);
    node.setDoubleProperty("friction", p.friction);
    node.setIntProperty("threads", (int) p.threads);
    node.setBoolProperty("allow_default_box", s.allowDefaultBox);
    node.setBoolProperty("all", s.all);
    SerializationNode &ps = node.createChildNode("Particles");
    for (size_t k = 0; k < s.particles.size(); k++)
      ps.createChildNode("Particle").setIntProperty("index", s.particles[k]);
    SerializationNode &fr = node.createChildNode("Frictions");
    for (double g : s.friction) fr.createChildNode("Friction").setDoubleProperty("value", g);
  }
  void *deserialize(const SerializationNode &node) const override
  {
    int version = node.getIntProperty("version");
    if (version != 3)
      throw OpenMMException("FluctlbLBForce: unsupported version " + std::to_string(version) +
                            " (versions 1 and 2 need the engine callbacks of older fluctlb: "
                            "rebuild the LBForce)");
    Spec s;
    FluctlbParams &p = s.params;
    if (api().params_default(&p) != FLUCTLB_OK)
      throw OpenMMException("FluctlbLBForce: no default parameters");
    s.json = node.getStringProperty("spec");
    p.agrid = node.getDoubleProperty("agrid");
    p.tau = node.getDoubleProperty("tau");
    p.density = node.getDoubleProperty("density");
    p.viscosity = node.getDoubleProperty("viscosity");
    p.bulk_viscosity =
        node.getBoolProperty("has_bulk_viscosity") ? node.getDoubleProperty("bulk_viscosity") : NAN;
    p.kt = node.getDoubleProperty("kt");
    p.seed = std::stoull(node.getStringProperty("seed"));
    p.force_density[0] = node.getDoubleProperty("fx");
    p.force_density[1] = node.getDoubleProperty("fy");
    p.force_density[2] = node.getDoubleProperty("fz");
    p.ghost = node.getIntProperty("ghost");
    p.noise = node.getIntProperty("noise");
    p.precision = node.getIntProperty("precision");
    p.friction = node.getDoubleProperty("friction");
    p.threads = (uint32_t) node.getIntProperty("threads");
    s.allowDefaultBox = node.getBoolProperty("allow_default_box");
    s.all = node.getBoolProperty("all");
    for (const SerializationNode &c : node.getChildNode("Particles").getChildren())
      s.particles.push_back(c.getIntProperty("index"));
    for (const SerializationNode &c : node.getChildNode("Frictions").getChildren())
      s.friction.push_back(c.getDoubleProperty("value"));
    auto *f = new LBForce(std::move(s));
    f->setForceGroup(node.getIntProperty("forceGroup", 0));
    f->setName(node.getStringProperty("name", "LBForce"));
    return f;
  }
};

const LBForce *asLBForce(void *force)
{
  return dynamic_cast<const LBForce *>(reinterpret_cast<Force *>(force));
}

void copyError(const std::string &msg, char *err, size_t len)
{
  if (err == nullptr || len == 0) return;
  size_t k = std::min(msg.size(), len - 1);
  std::copy(msg.begin(), msg.begin() + (long) k, err);
  err[k] = 0;
}

}    // namespace

// Called once by fluctlb.openmm with the path of the loaded fluctlb extension: resolves the
// C ABI there (no second engine) and registers the XML proxy. 0 on success, else 1 with the
// reason in `err`.
extern "C" __attribute__((visibility("default"))) int fluctlb_openmm_init(const char *engine_path,
                                                                          char *err, size_t len)
{
  static bool registered = false;
  if (!engine.ready) {
    void *lib = dlopen(engine_path, RTLD_NOW | RTLD_NOLOAD);
    if (lib == nullptr) {
      copyError(std::string("the fluctlb extension ") + engine_path + " is not loaded", err, len);
      return 1;
    }
    Engine e;
    bool ok = true;
    auto get = [&](auto &fn, const char *name) {
      fn = reinterpret_cast<std::remove_reference_t<decltype(fn)>>(dlsym(lib, name));
      if (fn == nullptr && ok) {
        copyError(std::string("the fluctlb extension has no ") + name + " (rebuild it)", err, len);
        ok = false;
      }
    };
    get(e.params_default, "fluctlb_params_default");
    get(e.solvent_new, "fluctlb_solvent_new");
    get(e.solvent_free, "fluctlb_solvent_free");
    get(e.last_error, "fluctlb_last_error");
    get(e.grid_shape, "fluctlb_grid_shape");
    get(e.set_integrator, "fluctlb_solvent_set_integrator");
    get(e.forces, "fluctlb_solvent_forces");
    get(e.steps, "fluctlb_solvent_steps");
    get(e.velocity_update_ratio, "fluctlb_velocity_update_ratio");
    // The handle stays open: the extension lives as long as the process.
    if (!ok) return 1;
    e.ready = true;
    engine = e;
  }
  if (!registered) {
    SerializationProxy::registerProxy(typeid(LBForce), new LBForceProxy());
    registered = true;
  }
  return 0;
}

// Whether an openmm::Force* (a SWIG pointer) is an LBForce.
extern "C" __attribute__((visibility("default"))) int fluctlb_openmm_is_lbforce(void *force)
{
  return asLBForce(force) != nullptr;
}

// The parameters (JSON, OpenMM units) of an LBForce; NULL if it is none.
extern "C" __attribute__((visibility("default"))) const char *fluctlb_openmm_spec(void *force)
{
  const LBForce *f = asLBForce(force);
  return f == nullptr ? nullptr : f->getSpec().json.c_str();
}

// The solvent of the Context an LBForce drives (NULL if none), with a serial number that is
// new for each solvent (`*serial` 0 if none).
extern "C" __attribute__((visibility("default"))) FluctlbSolvent *
fluctlb_openmm_solvent(void *force, uint64_t *serial)
{
  const LBForce *f = asLBForce(force);
  if (serial != nullptr) *serial = 0;
  if (f == nullptr || !f->attached()) return nullptr;
  if (serial != nullptr) *serial = f->attachment().serial;
  return f->attachment().solvent;
}

// A fresh solvent (fluid and coupling state) for the Context an LBForce drives. 0 on success,
// else 1 with the reason in `err`.
extern "C" __attribute__((visibility("default"))) int fluctlb_openmm_reset(void *force, char *err,
                                                                           size_t len)
{
  const LBForce *f = asLBForce(force);
  try {
    if (f == nullptr) throw OpenMMException("not an LBForce");
    if (!f->attached())
      throw OpenMMException("invalid parameter LBForce = not in a Context: create a Context "
                            "(or Simulation) with the System first");
    FluctlbParams p = f->attachment().params;
    f->attach(p);
  } catch (const std::exception &e) {
    copyError(e.what(), err, len);
    return 1;
  }
  return 0;
}

// The name of the on/off global parameter.
extern "C" __attribute__((visibility("default"))) const char *fluctlb_openmm_enabled_parameter()
{
  return ENABLED;
}
