// The compiled half of fluctlb.openmm.LBForce: an OpenMM Force whose CustomCPPForceImpl reads
// positions, the leapfrog velocities v(n-1/2) and the step count from the Context and forwards
// them to the engine (callbacks into the fluctlb Python module, set by fluctlb_openmm_init).
// No physics here: gather, forward, scatter, and OpenMM-side checks (integrator, other forces,
// time step, the on/off global parameter).
//
// A force holds a key naming its Python engine object (registry in src/python/openmm.rs) and
// the JSON spec of its parameters. XmlSerializer writes the spec only: deserializing builds a
// new engine object from it (callback `create`), so a copy never shares the original's fluid.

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

#include <algorithm>
#include <cstdint>
#include <map>
#include <sstream>
#include <string>
#include <vector>

using namespace OpenMM;

namespace {

// Global parameter switching the coupling off (0) or on (1, default), as openmm-torch does;
// fluctlb.openmm sets it to 0 during LocalEnergyMinimizer.minimize.
const char *const ENABLED = "fluctlb_lbforce_enabled";

struct Callbacks {
  int (*acquire)(uint64_t key) = nullptr;
  void (*release)(uint64_t key) = nullptr;
  int (*attach)(uint64_t key, double dt, const double *box, size_t n, const double *masses,
                char *err, size_t len) = nullptr;
  void (*detach)(uint64_t key) = nullptr;
  int (*compute)(uint64_t key, uint64_t step, size_t n, const double *x, const double *v,
                 const double *box, double *out, char *err, size_t len) = nullptr;
  int (*create)(const char *spec, uint64_t *key, char *err, size_t len) = nullptr;
};
Callbacks cb;

class LBForce;
bool isLBForce(const Force &f);

std::string num(double x)
{
  std::ostringstream s;
  s.precision(17);
  s << x;
  return s.str();
}

class LBForce : public Force {
 public:
  LBForce(uint64_t key, std::string spec) : key(key), spec(std::move(spec))
  {
    if (cb.acquire == nullptr || cb.acquire(key) != 0)
      throw OpenMMException("LBForce: unknown key " + std::to_string(key) +
                            " (build the force with fluctlb.openmm.LBForce in this process)");
  }
  ~LBForce() override { cb.release(key); }
  bool usesPeriodicBoundaryConditions() const override { return true; }
  uint64_t getKey() const { return key; }
  const std::string &getSpec() const { return spec; }

 protected:
  ForceImpl *createImpl() const override;

 private:
  uint64_t key;
  std::string spec;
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
    if (attached) cb.detach(owner.getKey());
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
    dt = verlet->getStepSize();
    std::vector<double> masses(system.getNumParticles());
    for (int i = 0; i < system.getNumParticles(); i++) masses[i] = system.getParticleMass(i);
    double box[3];
    boxLengths(context, box);
    char err[1024] = {0};
    if (cb.attach(owner.getKey(), dt, box, masses.size(), masses.data(), err, sizeof err) != 0)
      throw OpenMMException(std::string("LBForce: ") + err);
    attached = true;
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
    context.getVelocities(velocities);
    double box[3];
    boxLengths(context, box);
    char err[1024] = {0};
    if (cb.compute(owner.getKey(), (uint64_t) context.getStepCount(), positions.size(),
                   reinterpret_cast<const double *>(positions.data()),
                   reinterpret_cast<const double *>(velocities.data()), box,
                   reinterpret_cast<double *>(forces.data()), err, sizeof err) != 0)
      throw OpenMMException(std::string("LBForce: ") + err);
    return 0.0;
  }

 private:
  const LBForce &owner;
  bool attached = false;
  double dt = 0.0;
  std::vector<Vec3> velocities;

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
};

ForceImpl *LBForce::createImpl() const
{
  return new LBForceImpl(*this);
}

class LBForceProxy : public SerializationProxy {
 public:
  LBForceProxy() : SerializationProxy("FluctlbLBForce") {}
  void serialize(const void *object, SerializationNode &node) const override
  {
    const LBForce &f = *reinterpret_cast<const LBForce *>(object);
    node.setIntProperty("version", 2);
    node.setStringProperty("spec", f.getSpec());
    node.setIntProperty("forceGroup", f.getForceGroup());
    node.setStringProperty("name", f.getName());
  }
  void *deserialize(const SerializationNode &node) const override
  {
    if (node.getIntProperty("version") != 2)
      throw OpenMMException("FluctlbLBForce: unsupported version " +
                            std::to_string(node.getIntProperty("version")) +
                            " (version 1 held only a process-local key: rebuild the LBForce)");
    const std::string spec = node.getStringProperty("spec");
    uint64_t key = 0;
    if (node.hasProperty("pykey")) {
      // fluctlb.openmm.LBForce.__init__: the engine object exists already.
      key = std::stoull(node.getStringProperty("pykey"));
    } else {
      char err[1024] = {0};
      if (cb.create == nullptr || cb.create(spec.c_str(), &key, err, sizeof err) != 0)
        throw OpenMMException(std::string("FluctlbLBForce: ") + err);
    }
    auto *f = new LBForce(key, spec);
    f->setForceGroup(node.getIntProperty("forceGroup", 0));
    f->setName(node.getStringProperty("name", "LBForce"));
    return f;
  }
};

}    // namespace

// Called once by fluctlb.openmm with the engine's callbacks; registers the XML proxy.
extern "C" __attribute__((visibility("default"))) void
fluctlb_openmm_init(void *acquire, void *release, void *attach, void *detach, void *compute,
                    void *create)
{
  static bool registered = false;
  cb.acquire = reinterpret_cast<decltype(cb.acquire)>(acquire);
  cb.release = reinterpret_cast<decltype(cb.release)>(release);
  cb.attach = reinterpret_cast<decltype(cb.attach)>(attach);
  cb.detach = reinterpret_cast<decltype(cb.detach)>(detach);
  cb.compute = reinterpret_cast<decltype(cb.compute)>(compute);
  cb.create = reinterpret_cast<decltype(cb.create)>(create);
  if (!registered) {
    SerializationProxy::registerProxy(typeid(LBForce), new LBForceProxy());
    registered = true;
  }
}

// The engine key of an openmm::Force* (a SWIG pointer), 0 if it is not an LBForce.
extern "C" __attribute__((visibility("default"))) uint64_t fluctlb_openmm_force_key(void *force)
{
  auto *f = dynamic_cast<LBForce *>(reinterpret_cast<Force *>(force));
  return f == nullptr ? 0 : f->getKey();
}

// The name of the on/off global parameter.
extern "C" __attribute__((visibility("default"))) const char *fluctlb_openmm_enabled_parameter()
{
  return ENABLED;
}
