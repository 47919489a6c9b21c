// Umbrella header of the beaconloc C++ core.
#pragma once
#include "beaconloc/types.hpp"
#include "beaconloc/identify.hpp"
#include "beaconloc/odometry.hpp"
#include "beaconloc/solve.hpp"
#include "beaconloc/version.hpp"
