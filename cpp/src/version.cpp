#include "beaconloc/version.hpp"
namespace beaconloc {
const char* version() { return BEACONLOC_VERSION; }
}  // namespace beaconloc
