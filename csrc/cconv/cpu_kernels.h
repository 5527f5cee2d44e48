// Which of the op's hand-vectorised float32 kernels run (panel_gemm.h, geometry_avx2.h).
#pragma once

#include <cstdlib>
#include <cstring>

namespace lfcc {

// An x86-64 CPU with AVX2 and FMA, unless ATEN_CPU_CAPABILITY=default asks PyTorch, and so these
// ops, for scalar kernels (the same bits in the geometry; the GEMMs then run on at::mm).
inline bool avx2_kernels() {
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
  static const bool on = [] {
    const char* capability = std::getenv("ATEN_CPU_CAPABILITY");
    const bool scalar = capability != nullptr && std::strcmp(capability, "default") == 0;
    return !scalar && __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  }();
  return on;
#else
  return false;
#endif
}

}  // namespace lfcc
