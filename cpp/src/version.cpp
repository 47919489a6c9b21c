#include "beaconloc/version.hpp"

#include "simd.hpp"

namespace beaconloc {
const char* version() { return BEACONLOC_VERSION; }
const char* simd_paths() { return detail::avx2_enabled() ? "avx2+fma" : "portable"; }
}  // namespace beaconloc
