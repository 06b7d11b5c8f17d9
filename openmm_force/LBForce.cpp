// The compiled half of fluctlb.openmm.LBForce: an OpenMM Force whose CustomCPPForceImpl reads
// positions, the leapfrog velocities v(n-1/2) and the step count from the Context and forwards
// them to the engine (callbacks into the fluctlb Python module, set by fluctlb_openmm_init).
// No physics here: gather, forward, scatter, and OpenMM-side checks (integrator, barostat).
//
// A force is created by XmlSerializer from <Force type="FluctlbLBForce" key="K"/>; K names the
// Python object (registry in src/python/openmm.rs), kept alive while this force exists.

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

#include <cstdint>
#include <string>
#include <vector>

using namespace OpenMM;

namespace {

struct Callbacks {
  int (*acquire)(uint64_t key) = nullptr;
  void (*release)(uint64_t key) = nullptr;
  int (*attach)(uint64_t key, double dt, const double *box, size_t n, char *err, size_t len) =
      nullptr;
  void (*detach)(uint64_t key) = nullptr;
  int (*compute)(uint64_t key, uint64_t step, size_t n, const double *x, const double *v,
                 const double *box, double *out, char *err, size_t len) = nullptr;
};
Callbacks cb;

class LBForce : public Force {
 public:
  explicit LBForce(uint64_t key) : key(key)
  {
    if (cb.acquire == nullptr || cb.acquire(key) != 0)
      throw OpenMMException("LBForce: unknown key " + std::to_string(key) +
                            " (build the force with fluctlb.openmm.LBForce in this process)");
  }
  ~LBForce() override { cb.release(key); }
  bool usesPeriodicBoundaryConditions() const override { return true; }
  uint64_t getKey() const { return key; }

 protected:
  ForceImpl *createImpl() const override;

 private:
  uint64_t key;
};

class LBForceImpl : public CustomCPPForceImpl {
 public:
  explicit LBForceImpl(const LBForce &owner) : CustomCPPForceImpl(owner), owner(owner) {}
  ~LBForceImpl() override
  {
    if (attached) cb.detach(owner.getKey());
  }
  const LBForce &getOwner() const override { return owner; }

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
    for (int i = 0; i < system.getNumForces(); i++) {
      const Force &f = system.getForce(i);
      if (dynamic_cast<const MonteCarloBarostat *>(&f) ||
          dynamic_cast<const MonteCarloAnisotropicBarostat *>(&f) ||
          dynamic_cast<const MonteCarloFlexibleBarostat *>(&f) ||
          dynamic_cast<const MonteCarloMembraneBarostat *>(&f))
        throw OpenMMException("LBForce cannot be combined with a barostat: the lattice Boltzmann "
                              "grid needs a fixed box (force " + std::to_string(i) + ")");
    }
    double box[3];
    boxLengths(context, box);
    char err[1024] = {0};
    if (cb.attach(owner.getKey(), verlet->getStepSize(), box, (size_t) system.getNumParticles(),
                  err, sizeof err) != 0)
      throw OpenMMException(std::string("LBForce: ") + err);
    attached = true;
  }

  double computeForce(ContextImpl &context, const std::vector<Vec3> &positions,
                      std::vector<Vec3> &forces) override
  {
    // Vec3 is three contiguous doubles: the arrays go to the engine as they are.
    static_assert(sizeof(Vec3) == 3 * sizeof(double), "Vec3 layout");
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

ForceImpl *LBForce::createImpl() const { return new LBForceImpl(*this); }

class LBForceProxy : public SerializationProxy {
 public:
  LBForceProxy() : SerializationProxy("FluctlbLBForce") {}
  void serialize(const void *object, SerializationNode &node) const override
  {
    const LBForce &f = *reinterpret_cast<const LBForce *>(object);
    node.setIntProperty("version", 1);
    node.setStringProperty("key", std::to_string(f.getKey()));
    node.setIntProperty("forceGroup", f.getForceGroup());
    node.setStringProperty("name", f.getName());
  }
  void *deserialize(const SerializationNode &node) const override
  {
    if (node.getIntProperty("version") != 1)
      throw OpenMMException("FluctlbLBForce: unsupported version");
    auto *f = new LBForce(std::stoull(node.getStringProperty("key")));
    f->setForceGroup(node.getIntProperty("forceGroup", 0));
    f->setName(node.getStringProperty("name", "LBForce"));
    return f;
  }
};

}    // namespace

// Called once by fluctlb.openmm with the engine's callbacks; registers the XML proxy.
extern "C" __attribute__((visibility("default"))) void fluctlb_openmm_init(void *acquire,
                                                                           void *release,
                                                                           void *attach,
                                                                           void *detach,
                                                                           void *compute)
{
  static bool registered = false;
  cb.acquire = reinterpret_cast<decltype(cb.acquire)>(acquire);
  cb.release = reinterpret_cast<decltype(cb.release)>(release);
  cb.attach = reinterpret_cast<decltype(cb.attach)>(attach);
  cb.detach = reinterpret_cast<decltype(cb.detach)>(detach);
  cb.compute = reinterpret_cast<decltype(cb.compute)>(compute);
  if (!registered) {
    SerializationProxy::registerProxy(typeid(LBForce), new LBForceProxy());
    registered = true;
  }
}
