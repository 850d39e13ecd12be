// The xcal executable: `xcal simulate` and `xcal run` (SPEC sections 8-9).
#include <CLI/CLI.hpp>
#include <cstdio>
#include <string>

int main(int argc, char** argv) {
  CLI::App app{"xcal: cross-calibration of spacecraft LIDARs around small bodies"};
  app.set_version_flag("--version", std::string("xcal ") + XCAL_VERSION);
  app.require_subcommand(1);
  CLI11_PARSE(app, argc, argv);
  return 0;
}
