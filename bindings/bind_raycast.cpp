// Bindings of the raycast stage (filled in by the stage's change).
#include <nanobind/nanobind.h>
namespace nb = nanobind;

void bind_raycast(nb::module_& m) { (void)m; }
