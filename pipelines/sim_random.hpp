// The simulator's portable random draws (no library-specific distribution algorithms, so that a
// campaign is the same with any standard library): seeds mixed by splitmix64, uniform and
// normal values from an mt19937_64. Shared by simulate.cpp and sim_limb.cpp.
#pragma once

#include <cmath>
#include <cstdint>
#include <random>

namespace xcal::pipelines::sim_random {

inline std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

/// A seed for a stream of draws from up to three keys (seed, scan, purpose).
inline std::uint64_t mix(std::uint64_t a, std::uint64_t b, std::uint64_t c = 0) {
  return splitmix64(splitmix64(splitmix64(a) ^ b) ^ c);
}

/// [0, 1) with 53 random bits.
inline double uniform01(std::mt19937_64& g) { return static_cast<double>(g() >> 11) * 0x1.0p-53; }

/// Box-Muller, one value per call.
inline double normal(std::mt19937_64& g) {
  constexpr double kTwoPi = 6.28318530717958647692;
  const double u1 = uniform01(g) + 0x1.0p-54, u2 = uniform01(g);
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(kTwoPi * u2);
}

}  // namespace xcal::pipelines::sim_random
