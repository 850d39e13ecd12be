// Decoding a flash scan's files (HDF5 frames, telemetry CSV) in a child process with memory and
// time limits, so that a damaged file that makes libhdf5 crash, hang or allocate without bound
// fails that scan instead of the whole run. The child is a fresh process (the xcal executable's
// hidden `decode-flash` subcommand, spawned, never forked from the multithreaded parent); it
// writes the decoded arrays to its stdout, an anonymous memory file (memfd), in a small versioned
// framing (each array at a multiple of 8 bytes) that the parent seals and checks in full before
// it trusts a byte of it. See docs/pipeline.md and
// docs/formats.md.
#pragma once

#include <cstddef>
#include <optional>
#include <string>
#include <vector>

#include "lidar/flash_frames.hpp"
#include "lidar/telemetry.hpp"

namespace xcal::pipelines {

/// Limits of the decoder child. Defaults documented in docs/pipeline.md.
struct IsolationOptions {
  /// false: decode in this process (debugging, `xcal run --no-isolation`); same results.
  bool enabled = true;
  /// RLIMIT_AS of the child, bytes; 0: none. The largest file the reader accepts (2^28 pixel
  /// samples, 1.6 GB of arrays) decodes within the default with room for libhdf5's buffers.
  std::size_t memory_limit_bytes = std::size_t{4} << 30;
  /// Wall-clock limit of one decode, seconds; the child is killed (SIGKILL) when it is reached.
  /// The 7200-frame benchmark file decodes in 0.3 s; the default leaves room for a loaded host.
  double time_limit_s = 120.0;
  /// The program spawned with `decode-flash` arguments. "": xcal-decode-flash beside the running
  /// executable when it is there (it starts in milliseconds), else the running executable itself
  /// (/proc/self/exe: xcal's hidden subcommand). Tests name the xcal executable (XCAL_EXE).
  std::string executable;
  /// true: the decoded arrays are copied straight out of the child's memory
  /// (process_vm_readv: one copy, no pages of a memory file to allocate and free) while the
  /// child waits, when the system permits it (ptrace access to one's own child; a container's
  /// seccomp profile may deny it), else written by the child into the memory file and read
  /// from there. false: always the memory file. Same frames either way.
  bool read_child_memory = true;
  /// One message per broken rule, e.g. "time_limit_s = 0: must be > 0".
  std::vector<std::string> validate() const;
};

/// How a decode ended.
enum class DecodeStatus {
  kOk,           ///< frames (and telemetry) decoded and checked
  kBadInput,     ///< the decoder refused the file cleanly: input_error_* hold its InputError
  kCrashed,      ///< the child died by a signal or exited with an unexpected status
  kOutOfMemory,  ///< the child ran out of memory under its limit
  kTimedOut,     ///< the child was killed at the time limit
  kMalformed,    ///< the child's output is not a complete, consistent framing
  kInternal,     ///< the child failed with an internal error (message from the child)
  kSpawnFailed,  ///< the child could not be started (no executable, no pipe)
};

/// The lean decoder executable's file name (pipelines/decoder/main.cpp), installed beside xcal.
inline constexpr const char* kDecoderExecutableName = "xcal-decode-flash";

/// The program decode_flash_isolated spawns for `options` (see IsolationOptions::executable).
std::string decoder_executable(const IsolationOptions& options);

/// Human words for a status ("ok", "bad input", "crashed", ...).
const char* to_string(DecodeStatus status);

struct FlashDecodeResult {
  DecodeStatus status = DecodeStatus::kSpawnFailed;
  /// "" when ok; else "PATH: what happened", e.g. "lidar/gnc1_1.h5: decoder crashed (signal
  /// 11, SIGSEGV)"; for kBadInput the child's InputError what() (place and message through
  /// printable_text).
  std::string message;
  lidar::FlashFrames frames;                   ///< when ok, validate() is empty
  std::vector<lidar::TelemetryRow> telemetry;  ///< when ok and a telemetry file was given
  std::string input_error_path;                ///< kBadInput: InputError::path()
  std::string input_error_where;               ///< kBadInput: InputError::where()
  std::string input_error_message;             ///< kBadInput: the message after PATH:WHERE:
  /// When ok: whether the arrays came straight from the child's memory (else its memory file).
  bool from_child_memory = false;
  bool ok() const { return status == DecodeStatus::kOk; }
};

/// Decodes `frames_path` (and `telemetry_path` when given) in a child process under `options`'
/// limits, never throwing for anything the child does: read status and message. Reads the
/// frames first and the telemetry only when they decoded, as the in-process readers would.
/// Throws std::invalid_argument when options.validate() is not empty.
FlashDecodeResult decode_flash_isolated(const std::string& frames_path,
                                        const std::optional<std::string>& telemetry_path,
                                        const IsolationOptions& options);

/// A flash scan's decoded files, for the pipeline.
struct DecodedFlash {
  lidar::FlashFrames frames;
  std::vector<lidar::TelemetryRow> telemetry;  ///< empty without a telemetry file
};

/// The pipeline's decode of a flash scan's frames files (one child per file when isolated) and
/// its telemetry, the files merged by lidar::merge_flash_frames (which throws InputError for
/// files that overlap or name different instruments, UnsupportedInput for mixed window sizes).
/// Isolated when options.enabled, else lidar::read_flash_frames and
/// lidar::read_telemetry_csv in this process. Throws lidar::InputError: the reader's own
/// (path, where and message unchanged) for a file it refuses, and InputError(frames_path, "",
/// "decoder crashed (signal 11, SIGSEGV)" / "decoder ran out of memory (limit 4096 MiB)" /
/// "decoder timed out after 120 s" / "decoder returned malformed data (...)") for the rest;
/// std::runtime_error for kInternal and kSpawnFailed (an internal failure of xcal).
DecodedFlash decode_flash(const std::vector<std::string>& frames_paths,
                          const std::optional<std::string>& telemetry_path,
                          const IsolationOptions& options);

/// `text` with every byte that is not part of well-formed UTF-8, and every control character,
/// written as "\xNN": a damaged file's bytes quoted in a reader's message must not break the
/// report (strict JSON) or the one-line error. Printable UTF-8 is unchanged.
std::string printable_text(const std::string& text);

/// Exit statuses of the decoder child.
inline constexpr int kDecoderExitOk = 0;
inline constexpr int kDecoderExitInputError = 2;
inline constexpr int kDecoderExitOutOfMemory = 3;
inline constexpr int kDecoderExitInternal = 4;
inline constexpr int kDecoderExitUsage = 64;

/// The child's side, for `xcal decode-flash [--memory-limit-bytes N] FRAMES [TELEMETRY]`
/// (argv[1] is "decode-flash"; not in --help): applies the memory limit, RLIMIT_CORE 0 and
/// death with the parent and RLIMIT_FSIZE (the largest framing) to itself, decodes, and writes
/// the framing to the original stdout
/// (stray output of libraries goes to stderr). Returns the exit status. `before_decode`, when
/// given, runs after the limits are set, inside the decoder's error handling, with the framing's
/// file descriptor and the paths (test builds inject faults there).
using DecoderHook = void (*)(int out_fd, const std::vector<std::string>& paths);
int flash_decoder_main(int argc, char** argv, DecoderHook before_decode = nullptr);

/// Writes the framing of a decoded scan to `fd` from its start, replacing what was there
/// (docs/formats.md, "Isolated decoding"; the decoder child writes the same bytes, its arrays
/// decoded in place). Returns false when a write fails.
bool write_decoded_flash(int fd, const lidar::FlashFrames& frames,
                         const std::vector<lidar::TelemetryRow>* telemetry);

/// Reads and checks the framing that is the whole of the file `fd` (a memory file or a regular
/// file; read at offsets, from its start to its size); `expect_telemetry`: whether the frames must
/// come with telemetry rows. Sets `result` status kOk with frames/telemetry, kBadInput with the
/// input_error_* parts, kInternal with message, or kMalformed with a message saying what is wrong
/// (without the file: the caller adds it). Public for the tests of the framing.
void read_decoded_flash(int fd, bool expect_telemetry, FlashDecodeResult* result);

}  // namespace xcal::pipelines
