# The LAMMPS plugin of fluctlb: one shared object, lbfluctplugin.so, with the Rust engine linked
# in statically and only `lammpsplugin_init` exported. Built against the pip wheel
# lammps[mpi]==2025.7.22.4.0 (run by `make plugin`):
#   cmake -S lammps_fix -B target/lammps_fix -DPython_EXECUTABLE=.venv/bin/python \
#         -DFLUCTLB_STATICLIB=target/release/libfluctlb.a
cmake_minimum_required(VERSION 3.16)
project(fluctlb_lammps LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

set(Python_EXECUTABLE "python3" CACHE FILEPATH "the Python that has the lammps and mpich wheels")
set(FLUCTLB_STATICLIB "" CACHE FILEPATH "libfluctlb.a (cargo build --release)")
# The wheel's version string (LAMMPS_VERSION of version.h, which the wheel does not ship).
set(LAMMPS_VERSION_STRING "22 Jul 2025" CACHE STRING "version the plugin declares")

# The wheel's LAMMPSConfig.cmake points to the wrong directory: locate its files ourselves.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
    "import importlib.util, os; print(os.path.dirname(importlib.util.find_spec('lammps').origin))"
  OUTPUT_VARIABLE LAMMPS_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE rc)
if(NOT rc EQUAL 0 OR NOT EXISTS "${LAMMPS_ROOT}/include/lammps/fix.h")
  message(FATAL_ERROR "no lammps wheel with headers found by ${Python_EXECUTABLE} (got '${LAMMPS_ROOT}')")
endif()
# mpich's mpi.h: the wheel's pointers.h includes it.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
    "from importlib import metadata; print([str(f.locate().parent) for f in metadata.files('mpich') if f.name == 'mpi.h'][0])"
  OUTPUT_VARIABLE MPI_INCLUDE_DIR OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE rc)
if(NOT rc EQUAL 0 OR NOT EXISTS "${MPI_INCLUDE_DIR}/mpi.h")
  message(FATAL_ERROR "no mpi.h of the mpich wheel found by ${Python_EXECUTABLE}")
endif()
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
    "from importlib import metadata; print([str(f.locate().parent) for f in metadata.files('mpich') if f.name == 'libmpi.so.12'][0])"
  OUTPUT_VARIABLE MPI_LIB_DIR OUTPUT_STRIP_TRAILING_WHITESPACE)

add_library(LAMMPS::lammps SHARED IMPORTED)
set_target_properties(LAMMPS::lammps PROPERTIES
  IMPORTED_LOCATION "${LAMMPS_ROOT}/liblammps.so"
  INTERFACE_INCLUDE_DIRECTORIES "${LAMMPS_ROOT}/include/lammps;${MPI_INCLUDE_DIR}"
  INTERFACE_COMPILE_DEFINITIONS "LAMMPS_SMALLBIG")

if(NOT EXISTS "${FLUCTLB_STATICLIB}")
  message(FATAL_ERROR "FLUCTLB_STATICLIB='${FLUCTLB_STATICLIB}' does not exist (cargo build --release)")
endif()

add_library(lbfluctplugin MODULE fix_lb_fluct.cpp lbfluctplugin.cpp)
target_include_directories(lbfluctplugin PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}/../include")
target_compile_definitions(lbfluctplugin PRIVATE "FLUCTLB_LAMMPS_VERSION=\"${LAMMPS_VERSION_STRING}\"")
target_compile_options(lbfluctplugin PRIVATE -Wall -Wextra)
# No RPATH into the venv: liblammps (and its libmpi) are already loaded when LAMMPS dlopens us.
set_target_properties(lbfluctplugin PROPERTIES
  PREFIX "" SUFFIX ".so"
  CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON
  SKIP_BUILD_RPATH ON INSTALL_RPATH "")
# libmpi: the fix's transport calls MPI (the wheel's mpich, the one liblammps loaded).
target_link_libraries(lbfluctplugin PRIVATE LAMMPS::lammps "${MPI_LIB_DIR}/libmpi.so.12"
  "${FLUCTLB_STATICLIB}" pthread dl m)
# Export lammpsplugin_init only: the Rust symbols stay private (LAMMPS loads us RTLD_GLOBAL).
target_link_options(lbfluctplugin PRIVATE
  "-Wl,--version-script=${CMAKE_CURRENT_SOURCE_DIR}/exports.map"
  "-Wl,--exclude-libs,ALL" "-Wl,--no-undefined" "-Wl,--gc-sections"
  "-Wl,-rpath-link,${MPI_LIB_DIR}")
