// Run-time choice of the core's vector code paths (private header of the core).
// The core is compiled for the architecture's baseline (SSE2 on x86-64: no machine-specific flags);
// a few hot loops (the detector's circle-fit passes, the solvers' linearization) also have AVX2 + FMA
// versions, compiled by GCC / Clang function attributes and used when the CPU has both. The two paths
// compute the same sums and differ by rounding only (FMA). BEACONLOC_SIMD=portable in the environment
// (read once, at load time) keeps to the baseline paths, e.g. for results that do not depend on the
// CPU model; -DBEACONLOC_NO_AVX2 leaves the AVX2 code out.
#pragma once
#include <atomic>

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__)) && !defined(BEACONLOC_NO_AVX2)
#define BEACONLOC_AVX2_PATHS 1
#else
#define BEACONLOC_AVX2_PATHS 0
#endif

namespace beaconloc {
namespace detail {

extern std::atomic<bool> g_avx2_enabled;

/// The AVX2 + FMA paths are in use (the CPU has both, and neither BEACONLOC_SIMD=portable nor
/// set_avx2_enabled(false) turned them off).
inline bool avx2_enabled() { return g_avx2_enabled.load(std::memory_order_relaxed); }

/// The CPU runs AVX2 and FMA (always false without BEACONLOC_AVX2_PATHS).
bool cpu_has_avx2_fma();

/// Tests: the AVX2 paths on (when the CPU has them) or off. Returns the previous state.
bool set_avx2_enabled(bool on);

}  // namespace detail
}  // namespace beaconloc
