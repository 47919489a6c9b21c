#include <nanobind/nanobind.h>
#include "beaconloc/types.hpp"
namespace nb = nanobind;
using namespace beaconloc;

void bind_types(nb::module_& m) {
  m.def("wrap_angle", &wrap_angle, nb::arg("angle"), "Wrap an angle to (-pi, pi].");
}
