/* fix lb/fluct: couples the atoms of a group to the fluctuating lattice Boltzmann fluid of
   fluctlb. Only argument parsing, unit conversion and forwarding live here; the physics is the
   Rust engine behind include/fluctlb.h. */
#ifndef FLUCTLB_FIX_LB_FLUCT_H
#define FLUCTLB_FIX_LB_FLUCT_H

#include "fix.h"

#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "fluctlb.h"

#include <mpi.h>

namespace LAMMPS_NS {

class FixLbFluct : public Fix {
 public:
  FixLbFluct(class LAMMPS *, int, char **);
  ~FixLbFluct() override;
  int setmask() override;
  void init() override;
  void setup_pre_force(int) override;
  void post_force(int) override;
  void end_of_step() override;
  double compute_scalar() override;
  double compute_vector(int) override;
  void write_restart(FILE *) override;
  void restart(char *) override;

 private:
  FluctlbSolvent *solvent = nullptr;
  // The engine's parameters, set by key; a member, so freed also when the constructor throws.
  std::unique_ptr<FluctlbParamBuilder, void (*)(FluctlbParamBuilder *)> builder{
      fluctlb_params_new(), fluctlb_params_free};
  double agrid = 0.0, friction = 0.0, dt = 0.0;    // the builder's, for the fix's own checks
  struct Wall {
    int face;
    double v[3];
  };
  std::vector<Wall> walls_;
  double tau = 0.0;
  double box_lo[3] = {0, 0, 0}, box_hi[3] = {0, 0, 0};    // the box the fluid was made for
  double mvv2e = 1.0, ftm2v = 1.0;
  int output_every = 0;
  std::string output_file;
  FILE *out = nullptr;
  std::vector<double> xs, vs, fs, ms;
  std::vector<uint64_t> ids;
  std::vector<double> type_friction;    // per atom type (index 1..ntypes), 0: the global one
  std::vector<double> fr;               // friction of the gathered atoms
  bool per_type = false;
  double vector[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  std::string id_temp;    // internal `compute temp` of the fix's group (f_ID[9])
  class Compute *temperature = nullptr;
  bool want_friction = false;                     // `effective_friction yes`
  double friction_g = 0.0, friction_box = 0.0;    // f_ID[11], f_ID[10] (0 unless asked)
  bigint vector_step = -1;                        // timestep at which vector was computed
  std::string kt_arg;                             // kT as the user wrote it (for messages)
  bool threads_given = false;                     // `threads N` (else follow LAMMPS's thread count)
  uint32_t threads_now = 0;                       // what the engine was last told
  bool load_warned = false;
  double energy = 0.0;            // work of the coupling forces on the atoms so far (energy units)
  double energy_onestep = 0.0;    // that of the last step, per dt

  // Several MPI ranks: the fluid split like LAMMPS's brick of sub-domains.
  MPI_Comm lbcomm = MPI_COMM_NULL;    // world renumbered x fastest over comm->procgrid
  FluctlbTransport transport{};
  int procgrid[3] = {1, 1, 1};
  std::vector<double> splits;    // comm->xsplit, ysplit, zsplit when the fluid was made
  std::vector<uint64_t> cuts;    // the first node of each slab, per axis (fluctlb_grid_cuts)

  void create();
  void make_transport(const uint64_t *shape);
  void check_split(const char *when);
  void set(const char *key, const std::string &value);
  const char *get(const char *key);
  double get_number(const char *key);
  static std::string g17(double v);
  void check_box();
  void check(int status, const char *what);
  void gather();
  void add_forces();
  void observables(double *v8);
  void check_masses();
  void check_node_load();
  void set_threads();
  [[noreturn]] void create_failed(const char *what);
};

}    // namespace LAMMPS_NS

#endif
