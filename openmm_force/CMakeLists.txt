# The compiled part of fluctlb.openmm.LBForce: libfluctlb_openmm.so, built against the pinned
# openmm==8.6.1 wheel (OpenMM.libs/include, libOpenMM.so) by `make openmm-force`. It calls the
# engine's C ABI (include/fluctlb.h), whose symbols it resolves at run time in the fluctlb
# extension that `import fluctlb` loaded: nothing of Rust is linked here (one engine per process).
cmake_minimum_required(VERSION 3.16)
project(fluctlb_openmm LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(Python_EXECUTABLE "python3" CACHE FILEPATH "the Python that has the openmm wheel")

execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
    "import importlib.util, os; print(os.path.join(os.path.dirname(os.path.dirname(importlib.util.find_spec('openmm').origin)), 'OpenMM.libs'))"
  OUTPUT_VARIABLE OPENMM_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE rc)
if(NOT rc EQUAL 0 OR NOT EXISTS "${OPENMM_ROOT}/include/openmm/internal/CustomCPPForceImpl.h")
  message(FATAL_ERROR "no openmm wheel with headers found by ${Python_EXECUTABLE} (got '${OPENMM_ROOT}')")
endif()

add_library(OpenMM::OpenMM SHARED IMPORTED)
set_target_properties(OpenMM::OpenMM PROPERTIES
  IMPORTED_LOCATION "${OPENMM_ROOT}/lib/libOpenMM.so"
  INTERFACE_INCLUDE_DIRECTORIES "${OPENMM_ROOT}/include")

add_library(fluctlb_openmm MODULE LBForce.cpp)
target_include_directories(fluctlb_openmm PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}/../include")
target_compile_options(fluctlb_openmm PRIVATE -Wall -Wextra)
# libOpenMM.so is loaded by `import openmm` before this library: no RPATH into the venv.
set_target_properties(fluctlb_openmm PROPERTIES
  PREFIX "lib" SUFFIX ".so"
  CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON
  SKIP_BUILD_RPATH ON INSTALL_RPATH "")
target_link_libraries(fluctlb_openmm PRIVATE OpenMM::OpenMM ${CMAKE_DL_LIBS})
target_link_options(fluctlb_openmm PRIVATE "-Wl,--no-undefined")
