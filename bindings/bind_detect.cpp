// Bindings of the detect stage (filled in by the stage's change).
#include <nanobind/nanobind.h>
namespace nb = nanobind;

void bind_detect(nb::module_& m) { (void)m; }
