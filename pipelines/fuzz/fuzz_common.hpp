// Shared by the decoder fuzzers: a per-process scratch folder and whole-buffer file writes.
// Each fuzzer also writes its seed corpus when XCAL_FUZZ_MAKE_SEEDS names a folder (see
// scripts/fuzz.sh), so that the seeds always match the current formats.
#pragma once

#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

namespace xcal::fuzz {

inline const std::string& scratch_dir() {
  static const std::string dir = [] {
    const auto p =
        std::filesystem::temp_directory_path() / ("xcal_fuzz_" + std::to_string(::getpid()));
    std::filesystem::create_directories(p);
    return p.string();
  }();
  return dir;
}

inline void write_file(const std::string& path, const std::uint8_t* data, std::size_t size) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
}

inline std::string read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

/// The seed folder requested by scripts/fuzz.sh, or "" when fuzzing.
inline std::string seed_dir_requested() {
  const char* dir = std::getenv("XCAL_FUZZ_MAKE_SEEDS");
  return dir ? std::string(dir) : std::string();
}

/// For LLVMFuzzerInitialize: when scripts/fuzz.sh asks for the seed corpus, creates the folder,
/// writes it with make_seeds(folder) and exits; otherwise returns (fuzzing goes on).
template <typename MakeSeeds>
void make_seeds_if_requested(MakeSeeds make_seeds) {
  const std::string seeds = seed_dir_requested();
  if (seeds.empty()) return;
  std::filesystem::create_directories(seeds);
  make_seeds(seeds);
  std::exit(0);
}

}  // namespace xcal::fuzz
