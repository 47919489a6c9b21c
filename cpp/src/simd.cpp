// Run-time choice of the vector code paths: see simd.hpp.
#include "simd.hpp"

#include <cstdlib>
#include <cstring>

namespace beaconloc {
namespace detail {

bool cpu_has_avx2_fma() {
#if BEACONLOC_AVX2_PATHS
  static const bool yes = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  return yes;
#else
  return false;
#endif
}

namespace {
bool initial_state() {
  const char* v = std::getenv("BEACONLOC_SIMD");
  if (v && std::strcmp(v, "portable") == 0) return false;
  return cpu_has_avx2_fma();
}
}  // namespace

std::atomic<bool> g_avx2_enabled{initial_state()};

bool set_avx2_enabled(bool on) { return g_avx2_enabled.exchange(on && cpu_has_avx2_fma()); }

}  // namespace detail
}  // namespace beaconloc
