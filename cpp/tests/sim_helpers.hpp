// Test helpers shared by test_solve.cpp and test_identify.cpp: an independent measurement simulator.
#pragma once
#include <cmath>
#include <random>
#include <vector>

#include "beaconloc/types.hpp"

namespace beaconloc_test {
using namespace beaconloc;

/// Exact (r, phi) of map point b seen from the laser at T_map_base * T_base_laser.
inline Observation predict(const Pose2& T_map_base, const Pose2& T_base_laser, const Vec2& b, double sr = 0.005,
                           double sp = 0.003) {
  const Pose2 T_map_laser = T_map_base * T_base_laser;
  const Vec2 p_laser = T_map_laser.inverse().apply(b);
  Observation o;
  o.range = std::hypot(p_laser.x, p_laser.y);
  o.bearing = std::atan2(p_laser.y, p_laser.x);
  o.var_range = sr * sr;
  o.var_bearing = sp * sp;
  o.cov_range_bearing = 0.0;
  return o;
}

inline std::vector<Observation> simulate(const Pose2& T_map_base, const Pose2& T_base_laser, const std::vector<Vec2>& b,
                                         double sr, double sp, std::mt19937* rng) {
  std::normal_distribution<double> n01(0.0, 1.0);
  std::vector<Observation> out;
  for (const Vec2& bi : b) {
    Observation o = predict(T_map_base, T_base_laser, bi, sr, sp);
    if (rng) {
      o.range += sr * n01(*rng);
      o.bearing = wrap_angle(o.bearing + sp * n01(*rng));
    }
    out.push_back(o);
  }
  return out;
}

inline std::vector<Vec2> rectangle() { return {{0.90, 0.65}, {-0.90, 0.65}, {-0.90, -0.65}, {0.90, -0.65}}; }
inline std::vector<Vec2> asym5() {
  auto b = rectangle();
  b.push_back({0.35, 0.65});
  return b;
}
}  // namespace beaconloc_test
