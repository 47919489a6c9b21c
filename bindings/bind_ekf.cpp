// Bindings of the ekf stage (filled in by the stage's change).
#include <nanobind/nanobind.h>
namespace nb = nanobind;

void bind_ekf(nb::module_& m) { (void)m; }
