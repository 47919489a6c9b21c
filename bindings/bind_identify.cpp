// Bindings of the identify stage (filled in by the stage's change).
#include <nanobind/nanobind.h>
namespace nb = nanobind;

void bind_identify(nb::module_& m) { (void)m; }
