// xcal-decode-flash: the isolated flash decoder on its own, `xcal-decode-flash decode-flash
// [--memory-limit-bytes N] FRAMES [TELEMETRY]`, the same code as the hidden `xcal decode-flash`
// (pipelines/isolated_decode.hpp). `xcal run` spawns it when it sits beside the xcal executable:
// built from the readers' own sources with the static libhdf5 and libstdc++
// (pipelines/CMakeLists.txt), it starts in about 2 ms of CPU, where the xcal executable loads
// some 140 shared libraries first (OpenCV's image codecs and theirs).
#include "pipelines/isolated_decode.hpp"

int main(int argc, char** argv) { return xcal::pipelines::flash_decoder_main(argc, argv); }
