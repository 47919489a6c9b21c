#pragma once
namespace beaconloc {
/// Version string of the compiled core.
const char* version();
/// The vector code paths in use: "avx2+fma" (the CPU has both) or "portable" (SSE2 / scalar: no such
/// CPU, another architecture, or BEACONLOC_SIMD=portable in the environment when the core loaded).
const char* simd_paths();
}  // namespace beaconloc
