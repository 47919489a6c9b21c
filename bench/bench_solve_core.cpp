// Direct C++ timing of the solvers (no Python): ns per call, best of 15 repeats over 2000 problems.
//   g++ -std=c++17 -O3 -DBEACONLOC_VERSION=\"0\" -Icpp/include bench/bench_solve_core.cpp cpp/src/*.cpp -o /tmp/bench_solve_core
//   /tmp/bench_solve_core
// Problems: Robot@Factory Lite rectangle (4 beacons), random poses in the field, sigma_r = 5 mm,
// sigma_phi = 3 mrad, laser mounted at (0.15, 0, 0) unless stated. The 2-5 beacon rows (the sizes the
// identification solves, with an initial pose) take the first n of the rectangle + (0.35, 0.65).
// Last, the linearization kernels of the solver's private header (cpp/src/solve_linearize.hpp)
// alone: scalar, SSE2 and AVX2 + FMA (when the CPU has it), ns per linearization of n observations.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <functional>
#include <random>
#include <vector>

#include "../cpp/src/solve_linearize.hpp"
#include "beaconloc/solve.hpp"

using namespace beaconloc;

static double best_ns(int P, const std::function<void(int)>& f) {
  double best = 1e30;
  for (int r = 0; r < 15; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    for (int k = 0; k < P; ++k) f(k);
    const auto t1 = std::chrono::steady_clock::now();
    best = std::min(best, std::chrono::duration<double>(t1 - t0).count() / P * 1e9);
  }
  return best;
}

int main() {
  const Vec2 b[5] = {{0.90, 0.65}, {-0.90, 0.65}, {-0.90, -0.65}, {0.90, -0.65}, {0.35, 0.65}};
  const Pose2 T_bl{0.15, 0.0, 0.0};
  const int P = 2000;
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> ux(-0.8, 0.8), uy(-0.55, 0.55), ut(-kPi, kPi);
  std::normal_distribution<double> n01;
  std::vector<Observation> obs(4 * P), obs5(5 * P);
  std::vector<Pose2> truth(P), init(P);
  for (int k = 0; k < P; ++k) {
    truth[k] = {ux(rng), uy(rng), ut(rng)};
    init[k] = {truth[k].x + 0.02 * n01(rng), truth[k].y + 0.02 * n01(rng), truth[k].theta + 0.02 * n01(rng)};
    const Pose2 T_map_laser = truth[k] * T_bl;
    // the first 4 beacons into obs, all 5 into obs5 (5 mm, 3 mrad noise)
    auto observe = [&](int i, Observation& o) {
      const Vec2 p = T_map_laser.inverse().apply(b[i]);
      o.range = std::hypot(p.x, p.y) + 0.005 * n01(rng);
      o.bearing = std::atan2(p.y, p.x) + 0.003 * n01(rng);
      o.var_range = 0.005 * 0.005;
      o.var_bearing = 0.003 * 0.003;
    };
    for (int i = 0; i < 4; ++i) observe(i, obs[4 * k + i]);
    for (int i = 0; i < 5; ++i) observe(i, obs5[5 * k + i]);
  }
  volatile double sink = 0;
  long iters = 0;
  for (int k = 0; k < P; ++k) iters += solve_pose(&obs[4 * k], b, 4, T_bl, nullptr).iterations;
  std::printf("%-52s %8.1f ns  (mean %.2f iterations)\n", "solve_pose, 4 beacons + cov, closed-form start",
              best_ns(P, [&](int k) { sink = sink + solve_pose(&obs[4 * k], b, 4, T_bl, nullptr).pose.x; }),
              double(iters) / P);
  std::printf("%-52s %8.1f ns\n", "solve_pose, 4 beacons + cov, from initial pose",
              best_ns(P, [&](int k) { sink = sink + solve_pose(&obs[4 * k], b, 4, T_bl, &init[k]).pose.x; }));
  std::printf("%-52s %8.1f ns\n", "closed_form_pose, 4 beacons",
              best_ns(P, [&](int k) { sink = sink + closed_form_pose(&obs[4 * k], b, 4, T_bl).pose.x; }));
  for (const Pose2 mount : {Pose2{}, T_bl}) {
    std::printf("%-52s %8.1f ns\n", mount.x == 0 ? "total_triangulate, laser at the centre" : "total_triangulate, laser at (0.15, 0, 0)",
                best_ns(P, [&](int k) {
                  const double a[3] = {obs[4 * k].bearing, obs[4 * k + 1].bearing, obs[4 * k + 2].bearing};
                  sink = sink + total_triangulate(a, b, mount).T_map_base.x;
                }));
  }
  for (int n = 2; n <= 5; ++n) {
    char label[64];
    std::snprintf(label, sizeof label, "solve_pose, %d beacons + cov, from initial pose", n);
    std::printf("%-52s %8.1f ns\n", label,
                best_ns(P, [&](int k) { sink = sink + solve_pose(&obs5[5 * k], b, n, T_bl, &init[k]).pose.x; }));
  }
  const double sr[4] = {0.005, 0.005, 0.005, 0.005}, sp[4] = {0.003, 0.003, 0.003, 0.003};
  std::printf("%-52s %8.1f ns\n", "crlb, 4 beacons",
              best_ns(P, [&](int k) { sink = sink + crlb(truth[k], b, 4, T_bl, sr, sp).cov.m[0]; }));
  // The linearization kernels alone, at the truth (what Gauss-Newton's last iterations see).
  {
    using namespace solve_detail;
    std::vector<Prep> prep(5 * P);
    std::vector<LinPoint> lp(P);
    for (int k = 0; k < P; ++k) {
      for (int i = 0; i < 5; ++i) {
        const Observation& o = obs5[5 * k + i];
        Prep& q = prep[5 * k + i];
        q = Prep{b[i].x, b[i].y, o.range, std::cos(o.bearing), std::sin(o.bearing), 1 / o.var_range, 0.0,
                 1 / o.var_bearing, true, true};
      }
      lp[k] = lin_point(truth[k].x, truth[k].y, std::cos(truth[k].theta), std::sin(truth[k].theta), T_bl.x, T_bl.y,
                        std::cos(T_bl.theta), std::sin(T_bl.theta));
    }
    Normal N;
    for (int n = 2; n <= 5; ++n) {
      std::printf("linearize %d observations: scalar %5.1f ns", n, best_ns(P, [&](int k) {
                    linearize_scalar(&prep[5 * k], n, lp[k], N);
                    sink = sink + N.cost;
                  }));
#ifdef BEACONLOC_SOLVE_SSE2
      std::printf(", SSE2 %5.1f ns", best_ns(P, [&](int k) {
                    linearize_sse2(&prep[5 * k], n, lp[k], N);
                    sink = sink + N.cost;
                  }));
#endif
#ifdef BEACONLOC_SOLVE_AVX2
      if (detail::cpu_has_avx2_fma())
        std::printf(", AVX2+FMA %5.1f ns", best_ns(P, [&](int k) {
                      linearize_avx2(&prep[5 * k], n, lp[k], N);
                      sink = sink + N.cost;
                    }));
#endif
      std::printf("\n");
    }
  }
  return 0;
}
