// Umbrella header of the beaconloc C++ core.
#pragma once
#include "beaconloc/types.hpp"
#include "beaconloc/detect.hpp"
#include "beaconloc/odometry.hpp"
#include "beaconloc/version.hpp"
#include "beaconloc/ekf.hpp"
#include "beaconloc/associate.hpp"
#include "beaconloc/deskew.hpp"
