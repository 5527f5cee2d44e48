// The CPU features the ops' hand-vectorised kernels are written for, probed once per process: the one
// place every kernel that picks its instruction set at run time asks, and what lfcc::cpu_features()
// (ops.cpp) tells Python, so that Python decides as the kernels do.
//
// The kernels are compiled for their instruction sets by function attributes, not build flags, so a
// portable build (LFCC_PORTABLE=1) keeps them and these probes pick them at run time.
#pragma once

#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
// x86-64 with GCC or Clang: the target attributes, intrinsics and probes below exist.
#define LFCC_X86_64 1
#include <cpuid.h>
// A lambda does not inherit the target of the function it is written in: the lambdas inside targeted
// functions name it themselves, or a -march=native build on a CPU without the feature fails.
#define AVX2_FMA __attribute__((target("avx2,fma")))
#define AVX512F __attribute__((target("avx512f")))
#define AVX512_BF16 __attribute__((target("avx512f,avx512bf16")))
#endif

namespace lfcc {

struct CpuFeatures {
  bool avx2_fma = false;    // AVX2 and FMA: the float32 GEMM tiles, patch rows, geometry and search scan
  bool avx512f = false;     // AVX-512F: the GEMM's wider tiles, 16-wide tap sums
  bool avx512bf16 = false;  // AVX512-BF16: the bf16 GEMM tiles, rounding to bf16 in registers
  bool amx_bf16 = false;    // AMX-BF16 (CPUID leaf 7, EDX bit 22): where oneDNN's bf16 GEMMs win
};

// What the CPU reports, whatever ATEN_CPU_CAPABILITY says.
inline const CpuFeatures& cpu_reports() {
  static const CpuFeatures reported = [] {
    CpuFeatures f;
#ifdef LFCC_X86_64
    f.avx2_fma = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
    f.avx512f = __builtin_cpu_supports("avx512f");
    f.avx512bf16 = __builtin_cpu_supports("avx512bf16");
    unsigned a, b, c, d;
    f.amx_bf16 = __get_cpuid_count(7, 0, &a, &b, &c, &d) && (d >> 22 & 1u);
#endif
    return f;
  }();
  return reported;
}

// What the kernels use: cpu_reports(), or none of it where ATEN_CPU_CAPABILITY=default asks PyTorch,
// and so these ops, for scalar kernels (the same bits in the geometry and the search; the GEMMs then
// run on at::mm).
inline const CpuFeatures& cpu_features() {
  static const CpuFeatures used = [] {
    const char* capability = std::getenv("ATEN_CPU_CAPABILITY");
    const bool scalar = capability != nullptr && std::strcmp(capability, "default") == 0;
    return scalar ? CpuFeatures() : cpu_reports();
  }();
  return used;
}

// cpu_features() as the names lfcc::cpu_features() returns: those of its fields that are set, in order.
inline std::vector<std::string> cpu_feature_names() {
  const CpuFeatures& f = cpu_features();
  std::vector<std::string> names;
  if (f.avx2_fma) names.emplace_back("avx2_fma");
  if (f.avx512f) names.emplace_back("avx512f");
  if (f.avx512bf16) names.emplace_back("avx512bf16");
  if (f.amx_bf16) names.emplace_back("amx_bf16");
  return names;
}

}  // namespace lfcc
