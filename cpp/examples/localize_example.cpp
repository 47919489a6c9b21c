// Minimal example of linking beaconloc::core from a robot's C++ program.
#include <cstdio>
#include "beaconloc/beaconloc.hpp"

int main() {
  using namespace beaconloc;
  std::printf("beaconloc core %s\n", version());
  Pose2 T_map_base{0.2, 0.1, 0.3}, T_base_laser{0.15, 0.0, 0.0};
  Pose2 T_map_laser = T_map_base * T_base_laser;
  std::printf("T_map_laser = (%.4f, %.4f, %.4f)\n", T_map_laser.x, T_map_laser.y, T_map_laser.theta);
  return 0;
}
