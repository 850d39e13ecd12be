// Running a shell command from a test: its exit status and its output (stdout and stderr).
#pragma once

#include <sys/wait.h>

#include <cstdio>
#include <string>

namespace xcal::pipelines::testing {

struct Command {
  int status = -1;     ///< the exit status; -1 when it did not exit (a signal) or did not start
  std::string output;  ///< stdout and stderr
};

inline Command shell(const std::string& command) {
  Command c;
  FILE* pipe = ::popen((command + " 2>&1").c_str(), "r");
  if (!pipe) return c;
  char buf[4096];
  while (std::fgets(buf, sizeof buf, pipe)) c.output += buf;
  const int rc = ::pclose(pipe);
  c.status = WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
  return c;
}

}  // namespace xcal::pipelines::testing
