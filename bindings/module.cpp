// nanobind module beaconloc._core: one bind_* function per core stage, each in its own file.
#include <nanobind/nanobind.h>
#include "beaconloc/version.hpp"

namespace nb = nanobind;

void bind_types(nb::module_& m);
void bind_raycast(nb::module_& m);
void bind_detect(nb::module_& m);
void bind_solve(nb::module_& m);
void bind_identify(nb::module_& m);
void bind_ekf(nb::module_& m);
void bind_pipeline(nb::module_& m);
void bind_deskew(nb::module_& m);
void bind_tracker(nb::module_& m);

NB_MODULE(_core, m) {
  m.doc() = "beaconloc compiled core (C++17)";
  m.def("version", &beaconloc::version, "Version of the compiled core.");
  m.attr("__version__") = beaconloc::version();
  m.def("simd_paths", &beaconloc::simd_paths,
        "Vector code paths in use: 'avx2+fma' or 'portable' (BEACONLOC_SIMD=portable forces the latter).");
  bind_types(m);
  bind_raycast(m);
  bind_detect(m);
  bind_solve(m);
  bind_identify(m);
  bind_ekf(m);
  bind_pipeline(m);
  bind_deskew(m);
  bind_tracker(m);
}
