// Bindings of the solve stage (filled in by the stage's change).
#include <nanobind/nanobind.h>
namespace nb = nanobind;

void bind_solve(nb::module_& m) { (void)m; }
