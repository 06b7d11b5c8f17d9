// Registers `fix lb/fluct` with LAMMPS; the only symbol the plugin exports.
#include "fix_lb_fluct.h"
#include "lammpsplugin.h"

using namespace LAMMPS_NS;

static Fix *lb_fluct_creator(LAMMPS *lmp, int argc, char **argv)
{
  return new FixLbFluct(lmp, argc, argv);
}

extern "C" __attribute__((visibility("default"))) void lammpsplugin_init(void *lmp, void *handle,
                                                                         void *regfunc)
{
  lammpsplugin_t plugin;
  auto register_plugin = (lammpsplugin_regfunc) regfunc;
  plugin.version = FLUCTLB_LAMMPS_VERSION;
  plugin.style = "fix";
  plugin.name = "lb/fluct";
  plugin.info = "fluctuating lattice Boltzmann solvent (fluctlb)";
  plugin.author = "the fluctlb developers";
  plugin.creator.v2 = (lammpsplugin_factory2 *) &lb_fluct_creator;
  plugin.handle = handle;
  (*register_plugin)(&plugin, lmp);
}
