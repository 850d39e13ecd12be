// xcal-decode-flash: the isolated flash decoder on its own, `xcal-decode-flash decode-flash
// [--memory-limit-bytes N] FRAMES [TELEMETRY]`, the same code as the hidden `xcal decode-flash`
// (pipelines/isolated_decode.hpp). `xcal run` spawns it when it sits beside the xcal executable:
// it links only libhdf5 and what the flash reader needs, so it starts in a few ms, where the xcal
// executable loads some 140 shared libraries first (OpenCV's image codecs and theirs).
#include "pipelines/isolated_decode.hpp"

int main(int argc, char** argv) { return xcal::pipelines::flash_decoder_main(argc, argv); }
