// Umbrella header of the beaconloc C++ core: one header per stage, in data-flow order.
#pragma once
#include "beaconloc/types.hpp"
#include "beaconloc/version.hpp"
#include "beaconloc/odometry.hpp"
#include "beaconloc/raycast.hpp"
#include "beaconloc/detect.hpp"
#include "beaconloc/deskew.hpp"
#include "beaconloc/solve.hpp"
#include "beaconloc/identify.hpp"
#include "beaconloc/associate.hpp"
#include "beaconloc/ekf.hpp"
#include "beaconloc/pipeline.hpp"
