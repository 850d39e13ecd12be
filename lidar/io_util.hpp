// Small file helpers every writer shares: whole-or-nothing writes (temporary file + rename).
#pragma once

#include <functional>
#include <ostream>
#include <string>

namespace xcal::lidar {

/// Writes `path` through `fill` into "path.tmp-<pid>", then renames it over `path`. On any
/// exception the temporary file is removed and the exception re-thrown: no half-written output.
void write_file_atomically(const std::string& path, const std::function<void(std::ostream&)>& fill,
                           bool binary = false);

/// Renames a finished temporary file into place (for writers such as HDF5 that need a path).
/// Returns the temporary path to write to for `path`.
std::string temporary_path_for(const std::string& path);
void commit_temporary(const std::string& temporary_path, const std::string& path);

}  // namespace xcal::lidar
