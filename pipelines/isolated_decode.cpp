// The isolated flash decoder: the parent spawns the child (posix_spawn: no fork of the
// multithreaded parent), waits for it with a deadline, reads and checks the framing it left in
// a memory file and turns the child's end into a status; the child applies its limits, decodes
// and writes the framing.
#include "pipelines/isolated_decode.hpp"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/mman.h>
#include <sys/prctl.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <sys/uio.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <new>
#include <stdexcept>
#include <thread>

#include "lidar/errors.hpp"

extern char** environ;

namespace xcal::pipelines {
namespace {

using Clock = std::chrono::steady_clock;
namespace fs = std::filesystem;

// The framing (docs/formats.md, "Isolated decoding"): native byte order (parent and child are
// the same build on the same host), a 16-byte head, a body by kind, a 16-byte tail that repeats
// the byte count before it, then end of file.
constexpr char kHeadMagic[8] = {'x', 'c', 'a', 'l', 'F', 'L', 'S', 'H'};
constexpr char kTailMagic[8] = {'x', 'c', 'a', 'l', 'E', 'N', 'D', '.'};
constexpr std::uint32_t kFramingVersion = 2;
constexpr std::uint32_t kKindFrames = 1;
constexpr std::uint32_t kKindInputError = 2;
constexpr std::uint32_t kKindInternal = 3;
// The frames' head with the addresses of their arrays in the child's memory instead of the
// arrays, for the parent to copy them out (process_vm_readv) while the child waits.
constexpr std::uint32_t kKindFramesInMemory = 4;
// The parent's word to a child that holds its arrays for it (one byte on the done socket): not
// permitted here, write them in full to the memory file (the socket's end, instead: copied, end
// now).
constexpr char kParentSendInFull = 'F';

// Bounds the parent checks before it allocates anything: those of lidar::read_flash_frames
// (frames, pixel samples, pixels per frame), and generous ones for what the readers do not
// bound (telemetry rows, strings).
constexpr std::uint64_t kMaxFrames = std::uint64_t{1} << 22;
constexpr std::uint64_t kMaxPixelSamples = std::uint64_t{1} << 28;
constexpr std::uint64_t kMaxPixelsPerFrame = 65536;
constexpr std::uint64_t kMaxTelemetryRows = std::uint64_t{1} << 26;
constexpr std::uint32_t kMaxStringBytes = 1u << 16;

// The child's allocator, unless the user set GLIBC_TUNABLES: its arrays from one heap backed by
// transparent huge pages (no mmap per array), so that a fresh process faults its memory in 2 MiB
// at a time (3x fewer page faults: docs/performance.md, "Isolated flash decoding"). The
// child's heap is its own; nothing it decodes depends on it.
constexpr const char* kChildMallocTunables =
    "glibc.malloc.hugetlb=1:glibc.malloc.mmap_max=0:glibc.malloc.top_pad=67108864";
// The child's descriptor for its "output complete" byte (flash_decoder_main's --done-fd).
constexpr int kChildDoneFd = 3;
// The waitpid polling step on kernels without pidfds (before 5.3).
constexpr auto kPollStep = std::chrono::milliseconds(1);

struct Head {
  char magic[8];
  std::uint32_t version;
  std::uint32_t kind;
};
struct FramesBody {
  std::uint64_t n_frames;
  std::uint64_t n_samples;
  std::uint64_t n_telemetry_rows;
  std::uint32_t height;
  std::uint32_t width;
  std::uint32_t instrument_bytes;
  std::uint32_t has_telemetry;
};
struct ErrorBody {
  std::uint32_t path_bytes;
  std::uint32_t where_bytes;
  std::uint32_t message_bytes;
  std::uint32_t reserved;
};
struct Tail {
  char magic[8];
  std::uint64_t bytes_before;
};
// Kind 4's addresses, after the FramesBody: of the instrument's bytes, t_emit_tdb_s, range_m,
// intensity_dn, window_origin_px, gain, doe_mode and the telemetry rows, in that order (the
// order of kind 1's arrays), each u64 (0 for an empty array).
constexpr int kArrays = 8;
struct ArrayAddresses {
  std::uint64_t address[kArrays];
};
static_assert(sizeof(Head) == 16 && sizeof(FramesBody) == 40 && sizeof(ErrorBody) == 16 &&
              sizeof(Tail) == 16);
static_assert(sizeof(lidar::TelemetryRow) == 3 * sizeof(double));
static_assert(sizeof(std::array<std::int32_t, 2>) == 8);

// The frames record's layout (version 2): every array at a multiple of 8 bytes from the start
// (zero padding after the instrument and after each array whose bytes are not), so that the
// parent can read each array straight into its vector.
constexpr std::uint64_t padded(std::uint64_t bytes) { return (bytes + 7) / 8 * 8; }
struct FramesLayout {
  std::uint64_t instrument = 0, t = 0, range = 0, intensity = 0, origin = 0, gain = 0, doe = 0,
                telemetry = 0, tail = 0, total = 0;
};
constexpr FramesLayout layout_of(std::uint64_t instrument_bytes, std::uint64_t n_frames,
                                 std::uint64_t n_samples, std::uint64_t n_telemetry_rows) {
  FramesLayout l;
  l.instrument = sizeof(Head) + sizeof(FramesBody);
  l.t = l.instrument + padded(instrument_bytes);
  l.range = l.t + 8 * n_frames;
  l.intensity = l.range + padded(4 * n_samples);
  l.origin = l.intensity + padded(2 * n_samples);
  l.gain = l.origin + 8 * n_frames;
  l.doe = l.gain + padded(2 * n_frames);
  l.telemetry = l.doe + padded(n_frames);
  l.tail = l.telemetry + sizeof(lidar::TelemetryRow) * n_telemetry_rows;
  l.total = l.tail + sizeof(Tail);
  return l;
}

// The largest framing of frames the parent accepts (the bounds above): the child's
// RLIMIT_FSIZE, so that a runaway child cannot fill memory through its output file.
constexpr std::uint64_t kMaxFramingBytes =
    layout_of(kMaxStringBytes, kMaxFrames, kMaxPixelSamples, kMaxTelemetryRows).total;

// ---- writing (child) ----------------------------------------------------------------------

// Writes at an explicit offset (the frames record's parts go to their layout's places).
bool put_at(int fd, std::uint64_t offset, const void* data, std::size_t n) {
  const char* p = static_cast<const char*>(data);
  while (n > 0) {
    const ssize_t w = ::pwrite(fd, p, n, static_cast<off_t>(offset));
    if (w < 0 && errno == EINTR) continue;
    if (w <= 0) return false;
    p += w;
    n -= static_cast<std::size_t>(w);
    offset += static_cast<std::uint64_t>(w);
  }
  return true;
}

Head head_of(std::uint32_t kind) {
  Head h{};
  std::memcpy(h.magic, kHeadMagic, sizeof h.magic);
  h.version = kFramingVersion;
  h.kind = kind;
  return h;
}

Tail tail_of(std::uint64_t bytes_before) {
  Tail t{};
  std::memcpy(t.magic, kTailMagic, sizeof t.magic);
  t.bytes_before = bytes_before;
  return t;
}

// The frames' head of kinds 1 and 4.
FramesBody frames_body_of(const lidar::FlashFrames& frames,
                          const std::vector<lidar::TelemetryRow>* telemetry) {
  FramesBody b{};
  b.n_frames = frames.num_frames();
  b.n_samples = frames.range_m.size();
  b.n_telemetry_rows = telemetry ? telemetry->size() : 0;
  b.height = static_cast<std::uint32_t>(frames.height);
  b.width = static_cast<std::uint32_t>(frames.width);
  b.instrument_bytes = static_cast<std::uint32_t>(frames.instrument.size());
  b.has_telemetry = telemetry ? 1 : 0;
  return b;
}

bool write_error(int fd, std::uint32_t kind, const std::string& path, const std::string& where,
                 const std::string& message) {
  auto clip = [](const std::string& s) { return s.substr(0, kMaxStringBytes); };
  const std::string p = clip(path), w = clip(where), m = clip(message);
  const Head h = head_of(kind);
  ErrorBody b{};
  b.path_bytes = static_cast<std::uint32_t>(p.size());
  b.where_bytes = static_cast<std::uint32_t>(w.size());
  b.message_bytes = static_cast<std::uint32_t>(m.size());
  std::string bytes(reinterpret_cast<const char*>(&h), sizeof h);
  bytes.append(reinterpret_cast<const char*>(&b), sizeof b);
  bytes += p + w + m;
  const Tail t = tail_of(bytes.size());
  bytes.append(reinterpret_cast<const char*>(&t), sizeof t);
  return ::ftruncate(fd, 0) == 0 && put_at(fd, 0, bytes.data(), bytes.size());
}

// The message part of an InputError's what() ("PATH[:WHERE]: MESSAGE").
std::string message_of(const lidar::InputError& e) {
  const std::string prefix = e.path() + (e.where().empty() ? "" : ":" + e.where()) + ": ";
  std::string message = e.what();
  if (message.compare(0, prefix.size(), prefix) == 0) message.erase(0, prefix.size());
  return message;
}

// ---- reading (parent) ---------------------------------------------------------------------

// `count` elements, in huge pages before the first touch, as the readers do: on this project's
// VM a page fault costs more than the copy into the page.
template <typename T>
void sized_for_copy(std::vector<T>* v, std::uint64_t count) {
  v->reserve(static_cast<std::size_t>(count));
  lidar::advise_huge_pages(v->data(), v->capacity() * sizeof(T));
  v->resize(static_cast<std::size_t>(count));
}

// The framing's bytes, read at their layout's offsets (pread) with every length checked
// against the file's size first.
class Cursor {
 public:
  Cursor(int fd, std::uint64_t size) : fd_(fd), size_(size) {}
  // Whether the data holds [at, at + n) (else error() says where it ends).
  bool has(std::uint64_t at, std::uint64_t n, const char* what) {
    if (at + n <= size_) return true;
    return fail("truncated: end of data at byte " + std::to_string(size_) + " in " + what);
  }
  bool get(void* out, std::uint64_t at, std::size_t n, const char* what) {
    if (!has(at, n, what)) return false;
    char* p = static_cast<char*>(out);
    while (n > 0) {
      const ssize_t r = ::pread(fd_, p, n, static_cast<off_t>(at));
      if (r < 0 && errno == EINTR) continue;
      if (r < 0) return fail(std::string("read error: ") + std::strerror(errno));
      if (r == 0) return fail(std::string("read error: end of file in ") + what);
      p += r;
      n -= static_cast<std::size_t>(r);
      at += static_cast<std::uint64_t>(r);
    }
    return true;
  }
  template <typename T>
  bool get_vector(std::vector<T>* v, std::uint64_t at, std::uint64_t count, const char* what) {
    if (!has(at, count * sizeof(T), what)) return false;
    sized_for_copy(v, count);
    return get(v->data(), at, v->size() * sizeof(T), what);
  }
  bool get_string(std::string* s, std::uint64_t at, std::uint32_t n, const char* what) {
    s->resize(n);
    return get(s->data(), at, n, what);
  }
  // Zero bytes in [begin, end), fewer than 8: the padding after `what`.
  bool zeros(std::uint64_t begin, std::uint64_t end, const char* what) {
    char pad[8] = {};
    if (!get(pad, begin, static_cast<std::size_t>(end - begin), what)) return false;
    for (std::uint64_t i = 0; i < end - begin; ++i) {
      if (pad[i] != 0) return fail(std::string("padding after ") + what + " is not zero");
    }
    return true;
  }
  // The tail at `at`, then end of data.
  bool get_tail(std::uint64_t at) {
    Tail t{};
    if (!get(&t, at, sizeof t, "the tail")) return false;
    if (std::memcmp(t.magic, kTailMagic, sizeof t.magic) != 0) return fail("bad tail magic");
    if (t.bytes_before != at) {
      return fail("tail counts " + std::to_string(t.bytes_before) + " bytes, " +
                  std::to_string(at) + " came");
    }
    if (size_ > at + sizeof t) {
      return fail("data after the tail (byte " + std::to_string(at + sizeof t) + ")");
    }
    return true;
  }
  bool fail(std::string message) {
    if (error_.empty()) error_ = std::move(message);
    return false;
  }
  const std::string& error() const { return error_; }

 private:
  int fd_;
  std::uint64_t size_;
  std::string error_;
};

// Kind 1's and 4's head, checked against the readers' bounds before anything is allocated.
bool read_frames_head(Cursor& in, bool expect_telemetry, FramesBody* body) {
  FramesBody& b = *body;
  if (!in.get(&b, sizeof(Head), sizeof b, "the frames head")) return false;
  const std::uint64_t ppf = std::uint64_t{b.height} * b.width;
  if (b.height < 1 || b.width < 1 || ppf > kMaxPixelsPerFrame) {
    return in.fail("frames of " + std::to_string(b.height) + " x " + std::to_string(b.width) +
                   " pixels");
  }
  if (b.n_frames > kMaxFrames || b.n_samples > kMaxPixelSamples ||
      b.n_samples != b.n_frames * ppf) {
    return in.fail(std::to_string(b.n_frames) + " frames with " + std::to_string(b.n_samples) +
                   " pixel samples of " + std::to_string(ppf) + " a frame");
  }
  if (b.instrument_bytes > kMaxStringBytes || b.has_telemetry > 1 ||
      b.n_telemetry_rows > kMaxTelemetryRows || (b.has_telemetry == 0 && b.n_telemetry_rows) ||
      (b.has_telemetry == 1) != expect_telemetry) {
    return in.fail("instrument of " + std::to_string(b.instrument_bytes) +
                   " bytes, telemetry flag " + std::to_string(b.has_telemetry) + " with " +
                   std::to_string(b.n_telemetry_rows) + " rows (" +
                   (expect_telemetry ? "telemetry" : "no telemetry") + " asked for)");
  }
  return true;
}

// The checks of the readers' own results on what came, then kOk.
void check_frames(Cursor& in, FlashDecodeResult* result) {
  if (const auto errors = result->frames.validate(); !errors.empty()) {
    in.fail("inconsistent frames: " + errors.front());
    return;
  }
  // What lidar::read_telemetry_csv guarantees: finite, strictly increasing epochs.
  for (std::size_t i = 0; i < result->telemetry.size(); ++i) {
    const double t = result->telemetry[i].t_emit_tdb_s;
    if (!std::isfinite(t) || (i > 0 && !(t > result->telemetry[i - 1].t_emit_tdb_s))) {
      in.fail("telemetry row " + std::to_string(i) + ": epoch not finite and increasing");
      return;
    }
  }
  result->status = DecodeStatus::kOk;
}

void read_frames_body(Cursor& in, bool expect_telemetry, FlashDecodeResult* result) {
  FramesBody b{};
  if (!read_frames_head(in, expect_telemetry, &b)) return;
  const std::uint64_t n = b.n_frames, s = b.n_samples;
  const FramesLayout l = layout_of(b.instrument_bytes, n, s, b.n_telemetry_rows);
  lidar::FlashFrames& f = result->frames;
  f.height = static_cast<int>(b.height);
  f.width = static_cast<int>(b.width);
  if (!in.get_string(&f.instrument, l.instrument, b.instrument_bytes, "the instrument") ||
      !in.zeros(l.instrument + b.instrument_bytes, l.t, "the instrument") ||
      !in.get_vector(&f.t_emit_tdb_s, l.t, n, "t_emit_tdb_s") ||
      !in.get_vector(&f.range_m, l.range, s, "range_m") ||
      !in.zeros(l.range + 4 * s, l.intensity, "range_m") ||
      !in.get_vector(&f.intensity_dn, l.intensity, s, "intensity_dn") ||
      !in.zeros(l.intensity + 2 * s, l.origin, "intensity_dn") ||
      !in.get_vector(&f.window_origin_px, l.origin, n, "window_origin_px") ||
      !in.get_vector(&f.gain, l.gain, n, "gain") || !in.zeros(l.gain + 2 * n, l.doe, "gain") ||
      !in.get_vector(&f.doe_mode, l.doe, n, "doe_mode") ||
      !in.zeros(l.doe + n, l.telemetry, "doe_mode") ||
      !in.get_vector(&result->telemetry, l.telemetry, b.n_telemetry_rows, "the telemetry") ||
      !in.get_tail(l.tail)) {
    return;
  }
  check_frames(in, result);
}

// Whether kind 4's arrays could be copied out of the child.
enum class CopyOutcome { kDone, kNotPermitted };

// Kind 4: the arrays copied straight out of the child's memory at the addresses it gave, one
// process_vm_readv a array (each at most 1 GiB, below the call's 2 GiB cap); what came is then
// checked as kind 1's is. kNotPermitted when the system refuses the access itself.
CopyOutcome read_frames_in_memory(Cursor& in, pid_t pid, bool expect_telemetry,
                                  FlashDecodeResult* result) {
  FramesBody b{};
  if (!read_frames_head(in, expect_telemetry, &b)) return CopyOutcome::kDone;
  ArrayAddresses a{};
  const std::uint64_t at = sizeof(Head) + sizeof(FramesBody);
  if (!in.get(&a, at, sizeof a, "the array addresses") || !in.get_tail(at + sizeof a)) {
    return CopyOutcome::kDone;
  }
  const std::uint64_t n = b.n_frames, s = b.n_samples;
  lidar::FlashFrames& f = result->frames;
  f.height = static_cast<int>(b.height);
  f.width = static_cast<int>(b.width);
  f.instrument.resize(b.instrument_bytes);
  sized_for_copy(&f.t_emit_tdb_s, n);
  sized_for_copy(&f.range_m, s);
  sized_for_copy(&f.intensity_dn, s);
  sized_for_copy(&f.window_origin_px, n);
  sized_for_copy(&f.gain, n);
  sized_for_copy(&f.doe_mode, n);
  sized_for_copy(&result->telemetry, b.n_telemetry_rows);
  const std::pair<void*, std::size_t> local[kArrays] = {
      {f.instrument.data(), f.instrument.size()},
      {f.t_emit_tdb_s.data(), 8 * n},
      {f.range_m.data(), 4 * s},
      {f.intensity_dn.data(), 2 * s},
      {f.window_origin_px.data(), 8 * n},
      {f.gain.data(), 2 * n},
      {f.doe_mode.data(), n},
      {result->telemetry.data(), sizeof(lidar::TelemetryRow) * result->telemetry.size()}};
  for (int k = 0; k < kArrays; ++k) {
    if (local[k].second == 0) continue;
    iovec here{local[k].first, local[k].second};
    iovec there{reinterpret_cast<void*>(static_cast<std::uintptr_t>(a.address[k])),
                local[k].second};
    const ssize_t r = ::process_vm_readv(pid, &here, 1, &there, 1, 0);
    if (r < 0 && (errno == EPERM || errno == EACCES || errno == ENOSYS)) {
      return CopyOutcome::kNotPermitted;
    }
    if (r != static_cast<ssize_t>(local[k].second)) {
      in.fail(r < 0 ? std::string("cannot read the decoder's memory: ") + std::strerror(errno)
                    : "the decoder's memory held " + std::to_string(r) + " of " +
                          std::to_string(local[k].second) + " bytes of array " + std::to_string(k));
      return CopyOutcome::kDone;
    }
  }
  check_frames(in, result);
  result->from_child_memory = result->status == DecodeStatus::kOk;
  return CopyOutcome::kDone;
}

void read_error_body(Cursor& in, std::uint32_t kind, FlashDecodeResult* result) {
  ErrorBody b{};
  if (!in.get(&b, sizeof(Head), sizeof b, "the error head")) return;
  if (b.path_bytes > kMaxStringBytes || b.where_bytes > kMaxStringBytes ||
      b.message_bytes > kMaxStringBytes || b.reserved != 0 ||
      (kind == kKindInternal && (b.path_bytes || b.where_bytes))) {
    in.fail("error record of " + std::to_string(b.path_bytes) + " + " +
            std::to_string(b.where_bytes) + " + " + std::to_string(b.message_bytes) + " bytes");
    return;
  }
  std::string path, where, message;
  std::uint64_t at = sizeof(Head) + sizeof b;
  if (!in.get_string(&path, at, b.path_bytes, "the error's path") ||
      !in.get_string(&where, at += b.path_bytes, b.where_bytes, "the error's place") ||
      !in.get_string(&message, at += b.where_bytes, b.message_bytes, "the error's message") ||
      !in.get_tail(at + b.message_bytes)) {
    return;
  }
  if (kind == kKindInputError) {
    // A damaged file's bytes can reach the reader's message (an attribute quoted as read).
    where = printable_text(where);
    message = printable_text(message);
    result->status = DecodeStatus::kBadInput;
    result->message = lidar::InputError(path, where, message).what();
    result->input_error_path = std::move(path);
    result->input_error_where = std::move(where);
    result->input_error_message = std::move(message);
  } else {
    result->status = DecodeStatus::kInternal;
    result->message = printable_text(message);
  }
}

// ---- the child process --------------------------------------------------------------------

const char* signal_name(int sig) {
  switch (sig) {
    case SIGSEGV:
      return "SIGSEGV";
    case SIGBUS:
      return "SIGBUS";
    case SIGABRT:
      return "SIGABRT";
    case SIGFPE:
      return "SIGFPE";
    case SIGILL:
      return "SIGILL";
    case SIGKILL:
      return "SIGKILL";
    case SIGTERM:
      return "SIGTERM";
    case SIGTRAP:
      return "SIGTRAP";
    case SIGPIPE:
      return "SIGPIPE";
    case SIGXFSZ:
      return "SIGXFSZ";
    case SIGXCPU:
      return "SIGXCPU";
    case SIGSYS:
      return "SIGSYS";
    default:
      return "signal";
  }
}

std::string seconds_text(double s) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", s);
  return buf;
}

// Waits for `pid` until `deadline` (none when !has_deadline); false on timeout. Polls a pidfd
// when the kernel has them (5.3+), else waitpid(WNOHANG) in 1 ms steps.
bool wait_child(pid_t pid, bool has_deadline, Clock::time_point deadline, int* status) {
  if (!has_deadline) {
    while (::waitpid(pid, status, 0) < 0) {
      if (errno != EINTR) return true;
    }
    return true;
  }
#ifdef SYS_pidfd_open
  const int pidfd = static_cast<int>(::syscall(SYS_pidfd_open, pid, 0));
  if (pidfd >= 0) {
    bool exited = false;
    while (true) {
      const auto left = deadline - Clock::now();
      if (left <= Clock::duration::zero()) break;
      pollfd p{pidfd, POLLIN, 0};
      const int r = ::poll(
          &p, 1, static_cast<int>(std::chrono::ceil<std::chrono::milliseconds>(left).count()));
      if (r < 0 && errno == EINTR) continue;
      exited = r > 0;
      break;
    }
    ::close(pidfd);
    if (!exited) return false;
    while (::waitpid(pid, status, 0) < 0 && errno == EINTR) {
    }
    return true;
  }
#endif
  while (true) {
    const pid_t r = ::waitpid(pid, status, WNOHANG);
    if (r == pid) return true;
    if (r < 0 && errno != EINTR) return true;
    if (Clock::now() >= deadline) return false;
    std::this_thread::sleep_for(kPollStep);
  }
}

void kill_and_reap(pid_t pid, int* status) {
  ::kill(pid, SIGKILL);
  while (::waitpid(pid, status, 0) < 0 && errno == EINTR) {
  }
}

// Closes `fd` on a thread of its own: the memory file's last close frees its pages (11 000 of
// 4 KiB for a 7200-frame file), work that need not delay the scan (docs/performance.md,
// "Isolated flash decoding").
void close_in_background(int fd) {
  std::thread([fd] { ::close(fd); }).detach();
}

// Waits until the child has written its "output complete" byte on `done_fd` or closed it (it
// ended, whichever way) or `deadline` has passed; false on timeout.
bool wait_output(int done_fd, Clock::time_point deadline) {
  while (true) {
    const auto left = deadline - Clock::now();
    if (left <= Clock::duration::zero()) return false;
    pollfd p{done_fd, POLLIN, 0};
    const int r =
        ::poll(&p, 1, static_cast<int>(std::chrono::ceil<std::chrono::milliseconds>(left).count()));
    if (r < 0 && errno == EINTR) continue;
    if (r == 0) continue;  // the deadline is checked above
    // Readable or hung up (or a poll error): what the output holds, and the child's end, say
    // the rest.
    char byte = 0;
    while (::read(done_fd, &byte, 1) < 0 && errno == EINTR) {
    }
    return true;
  }
}

}  // namespace

std::string printable_text(const std::string& text) {
  std::string out;
  out.reserve(text.size());
  const auto* p = reinterpret_cast<const unsigned char*>(text.data());
  const std::size_t n = text.size();
  auto escape = [&](unsigned char c) {
    char buf[8];
    std::snprintf(buf, sizeof buf, "\\x%02x", c);
    out += buf;
  };
  for (std::size_t i = 0; i < n;) {
    const unsigned char c = p[i];
    if (c < 0x80) {
      if (c < 0x20 || c == 0x7f)
        escape(c);
      else
        out += static_cast<char>(c);
      ++i;
      continue;
    }
    // A well-formed UTF-8 sequence (RFC 3629: no overlongs, no surrogates, <= U+10FFFF).
    std::size_t len = 0;
    unsigned char lo = 0x80, hi = 0xbf;
    if (c >= 0xc2 && c <= 0xdf)
      len = 2;
    else if (c >= 0xe0 && c <= 0xef) {
      len = 3;
      if (c == 0xe0) lo = 0xa0;
      if (c == 0xed) hi = 0x9f;
    } else if (c >= 0xf0 && c <= 0xf4) {
      len = 4;
      if (c == 0xf0) lo = 0x90;
      if (c == 0xf4) hi = 0x8f;
    }
    bool ok = len > 0 && i + len <= n;
    for (std::size_t k = 1; ok && k < len; ++k) {
      const unsigned char b = p[i + k];
      ok = k == 1 ? (b >= lo && b <= hi) : (b >= 0x80 && b <= 0xbf);
    }
    if (ok) {
      out.append(text, i, len);
      i += len;
    } else {
      escape(c);
      ++i;
    }
  }
  return out;
}

std::string decoder_executable(const IsolationOptions& options) {
  if (!options.executable.empty()) return options.executable;
  static const std::string resolved = [] {
    std::error_code ec;
    const fs::path self = fs::read_symlink("/proc/self/exe", ec);
    if (!ec) {
      const fs::path beside = self.parent_path() / kDecoderExecutableName;
      if (::access(beside.c_str(), X_OK) == 0) return beside.string();
    }
    return std::string("/proc/self/exe");
  }();
  return resolved;
}

std::vector<std::string> IsolationOptions::validate() const {
  std::vector<std::string> errors;
  if (!(time_limit_s > 0) || !std::isfinite(time_limit_s) || time_limit_s > 1e6) {
    errors.push_back("decoder time_limit_s = " + seconds_text(time_limit_s) +
                     ": must be > 0 and <= 1e6");
  }
  if (memory_limit_bytes != 0 && memory_limit_bytes < (std::size_t{64} << 20)) {
    errors.push_back("decoder memory_limit_bytes = " + std::to_string(memory_limit_bytes) +
                     ": must be 0 (no limit) or >= 64 MiB (the executable itself needs that)");
  }
  return errors;
}

const char* to_string(DecodeStatus status) {
  switch (status) {
    case DecodeStatus::kOk:
      return "ok";
    case DecodeStatus::kBadInput:
      return "bad input";
    case DecodeStatus::kCrashed:
      return "crashed";
    case DecodeStatus::kOutOfMemory:
      return "out of memory";
    case DecodeStatus::kTimedOut:
      return "timed out";
    case DecodeStatus::kMalformed:
      return "malformed data";
    case DecodeStatus::kInternal:
      return "internal failure";
    case DecodeStatus::kSpawnFailed:
      return "not started";
  }
  return "?";
}

bool write_decoded_flash(int fd, const lidar::FlashFrames& frames,
                         const std::vector<lidar::TelemetryRow>* telemetry) {
  const Head h = head_of(kKindFrames);
  const FramesBody b = frames_body_of(frames, telemetry);
  const FramesLayout l = layout_of(b.instrument_bytes, b.n_frames, b.n_samples, b.n_telemetry_rows);
  const Tail t = tail_of(l.tail);
  auto put = [&](std::uint64_t at, const auto& v) {
    return put_at(fd, at, v.data(), v.size() * sizeof(v[0]));
  };
  // Emptied, then sized: the padding reads as zeros.
  return ::ftruncate(fd, 0) == 0 && ::ftruncate(fd, static_cast<off_t>(l.total)) == 0 &&
         put_at(fd, 0, &h, sizeof h) && put_at(fd, sizeof h, &b, sizeof b) &&
         put(l.instrument, frames.instrument) && put(l.t, frames.t_emit_tdb_s) &&
         put(l.range, frames.range_m) && put(l.intensity, frames.intensity_dn) &&
         put(l.origin, frames.window_origin_px) && put(l.gain, frames.gain) &&
         put(l.doe, frames.doe_mode) && (!telemetry || put(l.telemetry, *telemetry)) &&
         put_at(fd, l.tail, &t, sizeof t);
}

namespace {

// Kind 4: the frames' head and the addresses of their arrays in this process (the child), which
// must then stay as they are until the parent's word (decode_to).
bool write_frames_in_memory(int fd, const lidar::FlashFrames& frames,
                            const std::vector<lidar::TelemetryRow>* telemetry) {
  const Head h = head_of(kKindFramesInMemory);
  const FramesBody b = frames_body_of(frames, telemetry);
  auto at = [](const auto& v) {
    return v.empty() ? std::uint64_t{0} : reinterpret_cast<std::uintptr_t>(v.data());
  };
  const ArrayAddresses a{{at(frames.instrument), at(frames.t_emit_tdb_s), at(frames.range_m),
                          at(frames.intensity_dn), at(frames.window_origin_px), at(frames.gain),
                          at(frames.doe_mode), telemetry ? at(*telemetry) : std::uint64_t{0}}};
  const std::uint64_t tail_at = sizeof h + sizeof b + sizeof a;
  const Tail t = tail_of(tail_at);
  return ::ftruncate(fd, 0) == 0 && put_at(fd, 0, &h, sizeof h) &&
         put_at(fd, sizeof h, &b, sizeof b) && put_at(fd, sizeof h + sizeof b, &a, sizeof a) &&
         put_at(fd, tail_at, &t, sizeof t);
}

// The output's record, checked; kind 4 (the arrays held in the child `holder`) only when
// holder > 0, copied out of it. kNotPermitted: kind 4 could not be copied, nothing else done.
CopyOutcome read_output(int fd, pid_t holder, bool expect_telemetry, FlashDecodeResult* result) {
  result->status = DecodeStatus::kMalformed;
  result->message.clear();
  struct stat st {};
  if (::fstat(fd, &st) != 0) {
    result->message = std::string("cannot read the output: ") + std::strerror(errno);
    return CopyOutcome::kDone;
  }
  Cursor in(fd, static_cast<std::uint64_t>(st.st_size));
  Head h{};
  CopyOutcome outcome = CopyOutcome::kDone;
  if (in.get(&h, 0, sizeof h, "the head")) {
    if (std::memcmp(h.magic, kHeadMagic, sizeof h.magic) != 0) {
      in.fail("bad magic (not the decoder's framing)");
    } else if (h.version != kFramingVersion) {
      in.fail("framing version " + std::to_string(h.version) + ", this xcal reads " +
              std::to_string(kFramingVersion));
    } else if (h.kind == kKindFrames) {
      read_frames_body(in, expect_telemetry, result);
    } else if (h.kind == kKindFramesInMemory && holder > 0) {
      outcome = read_frames_in_memory(in, holder, expect_telemetry, result);
    } else if (h.kind == kKindInputError || h.kind == kKindInternal) {
      read_error_body(in, h.kind, result);
    } else {
      in.fail("unknown record kind " + std::to_string(h.kind));
    }
  }
  if (result->status == DecodeStatus::kMalformed || !in.error().empty()) {
    result->status = DecodeStatus::kMalformed;
    result->message = in.error();
    result->frames = lidar::FlashFrames{};
    result->telemetry.clear();
    result->from_child_memory = false;
  }
  return outcome;
}

}  // namespace

void read_decoded_flash(int fd, bool expect_telemetry, FlashDecodeResult* result) {
  read_output(fd, -1, expect_telemetry, result);
}

namespace {

// Tells the parent that the output is complete (one byte on `done_fd`, when it gave one), so
// that it may read the output while this process frees its memory and ends. A child that never
// gets here (a crash, a hang) leaves the parent to its end or its deadline.
void signal_done(int done_fd) {
  if (done_fd < 0) return;
  const char done = 1;
  while (::write(done_fd, &done, 1) < 0 && errno == EINTR) {
  }
}

// The parent's word on the done socket after kind 4: kParentSendInFull, or end of file (the
// arrays are copied, or the parent has gone: nothing more to do).
char parent_word(int done_fd) {
  char word = 0;
  while (::read(done_fd, &word, 1) < 0 && errno == EINTR) {
  }
  return word;
}

// Decoded frames out: kind 1 to the memory file, or (hold_for_read) kind 4 and the arrays held
// here for the parent to copy, in full to the memory file when it says it may not.
bool deliver(int out, int done_fd, bool hold_for_read, const lidar::FlashFrames& frames,
             const std::vector<lidar::TelemetryRow>* telemetry) {
  if (hold_for_read) {
    if (!write_frames_in_memory(out, frames, telemetry)) return false;
    signal_done(done_fd);
    if (parent_word(done_fd) != kParentSendInFull) return true;
  }
  const bool written = write_decoded_flash(out, frames, telemetry);
  signal_done(done_fd);
  return written;
}

// The child's work after its limits: decode, deliver the frames (or write the error record to
// `out` and signal_done); returns the decoder's exit status.
int decode_to(int out, int done_fd, bool hold_for_read, const std::vector<std::string>& paths,
              DecoderHook before_decode) {
  try {
    if (before_decode) before_decode(out, paths);
    // Decoded into this process's own memory (huge pages: lidar::advise_huge_pages and the
    // allocator settings above), then copied out by the parent (held) or written to the output
    // by the kernel: on this project's VM a page fault costs more than the copy, and the memory
    // file's pages mapped here would come 4 KiB at a time (docs/performance.md, "Isolated flash
    // decoding").
    const lidar::FlashFrames frames = lidar::read_flash_frames(paths[0]);
    std::vector<lidar::TelemetryRow> rows;
    if (paths.size() == 2) rows = lidar::read_telemetry_csv(paths[1]);
    return deliver(out, done_fd, hold_for_read, frames, paths.size() == 2 ? &rows : nullptr)
               ? kDecoderExitOk
               : kDecoderExitInternal;
  } catch (const lidar::InputError& e) {
    // The parent rebuilds the same InputError from its parts.
    write_error(out, kKindInputError, e.path(), e.where(), message_of(e));
    signal_done(done_fd);
    return kDecoderExitInputError;
  } catch (const std::bad_alloc&) {
    return kDecoderExitOutOfMemory;
  } catch (const std::exception& e) {
    write_error(out, kKindInternal, "", "", e.what());
    signal_done(done_fd);
    return kDecoderExitInternal;
  }
}

}  // namespace

int flash_decoder_main(int argc, char** argv, DecoderHook before_decode) {
  std::size_t memory_limit_bytes = 0;
  int done_fd = -1;
  bool hold_for_read = false;
  std::vector<std::string> paths;
  bool usage_error = false;
  for (int i = 2; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--memory-limit-bytes" && i + 1 < argc) {
      char* end = nullptr;
      memory_limit_bytes = std::strtoull(argv[++i], &end, 10);
      usage_error |= end == nullptr || *end != '\0';
    } else if (a == "--done-fd" && i + 1 < argc) {
      char* end = nullptr;
      done_fd = static_cast<int>(std::strtol(argv[++i], &end, 10));
      usage_error |= end == nullptr || *end != '\0' || done_fd < 3;
    } else if (a == "--hold-for-read") {
      hold_for_read = true;
    } else {
      paths.push_back(a);
    }
  }
  // Holding the arrays needs someone told that they are ready.
  usage_error |= hold_for_read && done_fd < 0;
  if (usage_error || paths.empty() || paths.size() > 2) {
    std::fprintf(
        stderr,
        "usage: xcal decode-flash [--memory-limit-bytes N] [--done-fd FD [--hold-for-read]] FRAMES "
        "[TELEMETRY] "
        "(spawned by xcal run; writes the decoder framing to stdout)\n");
    return kDecoderExitUsage;
  }
  // Die with the parent (a killed `xcal run` leaves no decoder behind); no core files of
  // damaged inputs; the memory limit before any byte of the file is read.
  ::prctl(PR_SET_PDEATHSIG, SIGKILL);
  const rlimit no_core{0, 0};
  ::setrlimit(RLIMIT_CORE, &no_core);
  const rlimit output{kMaxFramingBytes, kMaxFramingBytes};
  ::setrlimit(RLIMIT_FSIZE, &output);
  if (memory_limit_bytes > 0) {
    const rlimit as{memory_limit_bytes, memory_limit_bytes};
    if (::setrlimit(RLIMIT_AS, &as) != 0) {
      std::fprintf(stderr, "xcal decode-flash: cannot set RLIMIT_AS: %s\n", std::strerror(errno));
      return kDecoderExitInternal;
    }
  }
  // The framing goes to the stdout we were given; anything a library prints goes to stderr.
  const int out = ::fcntl(1, F_DUPFD_CLOEXEC, 3);
  if (out < 0 || ::dup2(2, 1) < 0) return kDecoderExitInternal;
  if (done_fd >= 0) ::fcntl(done_fd, F_SETFD, FD_CLOEXEC);
  return decode_to(out, done_fd, hold_for_read, paths, before_decode);
}

namespace {

std::vector<std::string> decoder_arguments(const std::string& exe, const std::string& frames_path,
                                           const std::optional<std::string>& telemetry_path,
                                           const IsolationOptions& options) {
  std::vector<std::string> args = {exe, "decode-flash", "--done-fd", std::to_string(kChildDoneFd)};
  if (options.memory_limit_bytes > 0) {
    args.push_back("--memory-limit-bytes");
    args.push_back(std::to_string(options.memory_limit_bytes));
  }
  args.push_back(frames_path);
  if (telemetry_path) args.push_back(*telemetry_path);
  return args;
}

// The child's environment: ours, with the allocator re-exec of main.cpp switched off (the
// decoder is short-lived; its allocator does not change what it decodes). The added variables
// live in *storage, which the caller keeps until the spawn.
std::vector<char*> child_environment(std::vector<std::string>* storage) {
  std::vector<char*> envp;
  bool tuned = false, tunables = false;
  for (char** e = environ; e && *e; ++e) {
    if (std::strncmp(*e, "XCAL_MALLOC_TUNED=", 18) == 0) tuned = true;
    if (std::strncmp(*e, "GLIBC_TUNABLES=", 15) == 0) tunables = true;
    envp.push_back(*e);
  }
  storage->reserve(2);
  if (!tuned) envp.push_back(storage->emplace_back("XCAL_MALLOC_TUNED=1").data());
  if (!tunables) {
    envp.push_back(
        storage->emplace_back(std::string("GLIBC_TUNABLES=") + kChildMallocTunables).data());
  }
  envp.push_back(nullptr);
  return envp;
}

// Starts the decoder with stdin /dev/null, stdout `out`, `done` as kChildDoneFd, no other
// descriptor of ours, default signal dispositions and an empty mask. Returns posix_spawn's error
// (0: started).
int spawn_decoder(const std::string& exe, std::vector<std::string>& args, std::vector<char*>& envp,
                  int out, int done, pid_t* pid) {
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawnattr_t attr;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);
  posix_spawn_file_actions_adddup2(&actions, out, 1);
  posix_spawn_file_actions_adddup2(&actions, done, kChildDoneFd);
#if defined(__GLIBC__) && (__GLIBC__ > 2 || (__GLIBC__ == 2 && __GLIBC_MINOR__ >= 34))
  // Nothing else of ours (files other threads opened without O_CLOEXEC) reaches the child.
  posix_spawn_file_actions_addclosefrom_np(&actions, kChildDoneFd + 1);
#endif
  posix_spawnattr_init(&attr);
  sigset_t none, all;
  sigemptyset(&none);
  sigfillset(&all);
  posix_spawnattr_setsigmask(&attr, &none);
  posix_spawnattr_setsigdefault(&attr, &all);
  posix_spawnattr_setflags(&attr, POSIX_SPAWN_SETSIGMASK | POSIX_SPAWN_SETSIGDEF);
  const int error = ::posix_spawn(pid, exe.c_str(), &actions, &attr, argv.data(), envp.data());
  posix_spawn_file_actions_destroy(&actions);
  posix_spawnattr_destroy(&attr);
  return error;
}

struct ChildFailure {
  DecodeStatus status;
  std::string what;
};

// What happened, most telling first: a signal of the child's own (a crash stays a crash even
// when its output is cut short), our kill at the deadline, a kill by someone else (the kernel's
// out-of-memory killer), exit statuses that are not the decoder's own (a sanitizer's, a foreign
// program's), then the decoder's statuses, which must agree with the record. None: a good decode
// or a bad-input record (the reader's own refusal).
std::optional<ChildFailure> child_failure(int status, bool timed_out, bool malformed,
                                          const FlashDecodeResult& result,
                                          const IsolationOptions& options, const std::string& exe) {
  if (WIFSIGNALED(status) && WTERMSIG(status) != SIGKILL) {
    const int sig = WTERMSIG(status);
    return ChildFailure{DecodeStatus::kCrashed, "decoder crashed (signal " + std::to_string(sig) +
                                                    ", " + signal_name(sig) + ")"};
  }
  if (timed_out) {
    return ChildFailure{DecodeStatus::kTimedOut,
                        "decoder timed out after " + seconds_text(options.time_limit_s) + " s"};
  }
  if (WIFSIGNALED(status)) {
    return ChildFailure{DecodeStatus::kCrashed, "decoder was killed (signal 9, SIGKILL)"};
  }
  const int code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  if (code == kDecoderExitOutOfMemory) {
    return ChildFailure{DecodeStatus::kOutOfMemory,
                        "decoder ran out of memory (limit " +
                            std::to_string(options.memory_limit_bytes >> 20) + " MiB)"};
  }
  if (code == kDecoderExitUsage) {
    return ChildFailure{DecodeStatus::kInternal,
                        "decoder " + exe + " refused its arguments (exit status 64)"};
  }
  if (code != kDecoderExitOk && code != kDecoderExitInputError && code != kDecoderExitInternal) {
    return ChildFailure{DecodeStatus::kCrashed,
                        "decoder failed (exit status " + std::to_string(code) + ")"};
  }
  if (malformed) {
    return ChildFailure{DecodeStatus::kMalformed,
                        "decoder returned malformed data (" + result.message + ")"};
  }
  const bool consistent =
      (code == kDecoderExitOk && result.status == DecodeStatus::kOk) ||
      (code == kDecoderExitInputError && result.status == DecodeStatus::kBadInput) ||
      (code == kDecoderExitInternal && result.status == DecodeStatus::kInternal);
  if (!consistent) {
    return ChildFailure{DecodeStatus::kMalformed, "decoder returned malformed data (exit status " +
                                                      std::to_string(code) + " with a " +
                                                      to_string(result.status) + " record)"};
  }
  if (result.status == DecodeStatus::kInternal) {
    return ChildFailure{DecodeStatus::kInternal, "decoder failed: " + result.message};
  }
  return std::nullopt;
}

// A running decoder child and this side's descriptors of it.
struct Child {
  pid_t pid = -1;
  int out = -1;   ///< its stdout: the memory file
  int talk = -1;  ///< this end of its kChildDoneFd socket: its "done" bytes, our word to it
  bool holds = false;
};

// The memory file, the socket and the child; "" when it runs, else what failed. The output is
// an anonymous memory file that the child writes through without waiting for us (a pipe made
// child and parent take turns every pipe's worth, which on a loaded machine cost a scheduler
// wait each: 3x the decode). All close-on-exec, so that a decoder spawned at the same time for
// another scan inherits none of them.
std::string start_child(const std::string& exe, std::vector<std::string>& args,
                        std::vector<char*>& envp, bool hold, Child* c) {
  c->out = ::memfd_create("xcal-decode-flash", MFD_CLOEXEC | MFD_ALLOW_SEALING);
  if (c->out < 0)
    return std::string("cannot make the decoder's output file: ") + std::strerror(errno);
  int talk[2] = {-1, -1};
  if (::socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0, talk) != 0) {
    return std::string("cannot make the decoder's socket: ") + std::strerror(errno);
  }
  if (hold) args.insert(args.begin() + 2, "--hold-for-read");
  const int error = spawn_decoder(exe, args, envp, c->out, talk[1], &c->pid);
  ::close(talk[1]);
  c->talk = talk[0];
  c->holds = hold;
  if (error != 0) return "cannot start the decoder " + exe + ": " + std::strerror(error);
  return "";
}

// One byte to the child, never a SIGPIPE when it has gone.
void tell(int fd, char word) {
  while (::send(fd, &word, 1, MSG_NOSIGNAL) < 0 && errno == EINTR) {
  }
}

// The child's output into *result once it is complete (its "done" byte) or the child has ended:
// its arrays copied out of its memory while it waits (kind 4), or, where the system does not
// permit that, asked for in full and read from the memory file, sealed first, so that it can no
// longer change while it is checked and read, whoever else holds it (the child, still ending; a
// process it left behind). False on timeout.
bool collect_output(Child& c, bool expect_telemetry, Clock::time_point deadline,
                    FlashDecodeResult* result) {
  if (!wait_output(c.talk, deadline)) return false;
  if (c.holds) {
    if (read_output(c.out, c.pid, expect_telemetry, result) == CopyOutcome::kDone) return true;
    tell(c.talk, kParentSendInFull);
    if (!wait_output(c.talk, deadline)) return false;
  }
  if (::fcntl(c.out, F_ADD_SEALS, F_SEAL_SHRINK | F_SEAL_GROW | F_SEAL_WRITE) != 0) {
    result->status = DecodeStatus::kMalformed;
    result->message = std::string("cannot seal the output: ") + std::strerror(errno);
    return true;
  }
  read_decoded_flash(c.out, expect_telemetry, result);
  return true;
}

}  // namespace

FlashDecodeResult decode_flash_isolated(const std::string& frames_path,
                                        const std::optional<std::string>& telemetry_path,
                                        const IsolationOptions& options) {
  if (const auto errors = options.validate(); !errors.empty()) {
    throw std::invalid_argument("IsolationOptions: " + errors.front());
  }
  FlashDecodeResult result;
  auto failed = [&](DecodeStatus status, const std::string& what) {
    result.status = status;
    result.message = frames_path + ": " + what;
    result.frames = lidar::FlashFrames{};
    result.telemetry.clear();
    result.from_child_memory = false;
    return result;
  };
  const std::string exe = decoder_executable(options);
  std::vector<std::string> args = decoder_arguments(exe, frames_path, telemetry_path, options);
  std::vector<std::string> env_storage;
  std::vector<char*> envp = child_environment(&env_storage);
  Child child;
  const auto t0 = Clock::now();
  const std::string not_started = start_child(exe, args, envp, options.read_child_memory, &child);
  if (!not_started.empty()) {
    if (child.talk >= 0) ::close(child.talk);
    if (child.out >= 0) ::close(child.out);
    return failed(DecodeStatus::kSpawnFailed, not_started);
  }
  const auto deadline = t0 + std::chrono::duration_cast<Clock::duration>(
                                 std::chrono::duration<double>(options.time_limit_s));
  int status = 0;
  bool timed_out = !collect_output(child, telemetry_path.has_value(), deadline, &result);
  // Closed, the socket lets a child that holds its arrays end (they are copied).
  ::close(child.talk);
  const bool malformed = !timed_out && result.status == DecodeStatus::kMalformed;
  // Its end, within the same deadline: a child that hangs after its output is still a hang.
  if (!timed_out) timed_out = !wait_child(child.pid, true, deadline, &status);
  if (timed_out) kill_and_reap(child.pid, &status);
  close_in_background(child.out);
  if (const auto f = child_failure(status, timed_out, malformed, result, options, exe))
    return failed(f->status, f->what);
  return result;
}

namespace {

// One frames file (and the telemetry, when given), as decode_flash says.
DecodedFlash decode_flash_file(const std::string& frames_path,
                               const std::optional<std::string>& telemetry_path,
                               const IsolationOptions& options) {
  DecodedFlash d;
  if (!options.enabled) {
    try {
      d.frames = lidar::read_flash_frames(frames_path);
      if (telemetry_path) d.telemetry = lidar::read_telemetry_csv(*telemetry_path);
    } catch (const lidar::InputError& e) {
      // As the isolated decoder does: the same message either way.
      throw lidar::InputError(e.path(), printable_text(e.where()), printable_text(message_of(e)));
    }
    return d;
  }
  FlashDecodeResult r = decode_flash_isolated(frames_path, telemetry_path, options);
  switch (r.status) {
    case DecodeStatus::kOk:
      d.frames = std::move(r.frames);
      d.telemetry = std::move(r.telemetry);
      return d;
    case DecodeStatus::kBadInput:
      throw lidar::InputError(r.input_error_path, r.input_error_where, r.input_error_message);
    case DecodeStatus::kInternal:
    case DecodeStatus::kSpawnFailed:
      throw std::runtime_error(r.message);
    default:
      // r.message is "FRAMES_PATH: what happened": the same text as InputError's what().
      throw lidar::InputError(frames_path, "", r.message.substr(frames_path.size() + 2));
  }
}

}  // namespace

DecodedFlash decode_flash(const std::vector<std::string>& frames_paths,
                          const std::optional<std::string>& telemetry_path,
                          const IsolationOptions& options) {
  if (frames_paths.empty()) throw std::invalid_argument("decode_flash: no frames file");
  DecodedFlash d = decode_flash_file(frames_paths.front(), telemetry_path, options);
  if (frames_paths.size() == 1) return d;
  // Each file in its own child (one file's crash names that file), then merged here.
  std::vector<lidar::FlashFrames> parts;
  parts.push_back(std::move(d.frames));
  for (std::size_t k = 1; k < frames_paths.size(); ++k)
    parts.push_back(decode_flash_file(frames_paths[k], std::nullopt, options).frames);
  d.frames = lidar::merge_flash_frames(std::move(parts), frames_paths);
  return d;
}

}  // namespace xcal::pipelines
