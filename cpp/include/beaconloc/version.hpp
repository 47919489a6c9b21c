#pragma once
namespace beaconloc {
/// Version string of the compiled core.
const char* version();
}  // namespace beaconloc
