// Schemas of the namespace `lfcc`. Semantics, shapes and dtypes: radius_search/radius_search.h
// and cconv/cconv.h. Kernels are registered per backend in the *_cpu.cpp files (later
// *_cuda.cu beside them); autograd and fake kernels are registered from Python
// (pipeline/ops/registration.py). The ops that take no tensor (build_info, cpu_features) have one
// kernel for every backend, given with their schema here.
#include <Python.h>
#include <torch/library.h>

#include <string>

#include "cpu_features.h"

#ifndef LFCC_BUILD_INFO
#define LFCC_BUILD_INFO "unknown build"
#endif

// An importable module `pipeline._C` whose import registers the ops below.
extern "C" PyObject* PyInit__C(void) {
  static struct PyModuleDef module_def = {PyModuleDef_HEAD_INIT, "_C", nullptr, -1, nullptr};
  return PyModule_Create(&module_def);
}

namespace lfcc {

std::string build_info() {
  std::string info = LFCC_BUILD_INFO ", compiler gcc " __VERSION__;
#ifdef _OPENMP
  info += ", OpenMP " + std::to_string(_OPENMP);
#endif
  info += ", backends CPU";
  return info;
}

TORCH_LIBRARY(lfcc, m) {
  m.def("radius_search(Tensor points, Tensor queries, float radius, bool ignore_query_point) -> "
        "(Tensor row_splits, Tensor indices, Tensor sqdist)");
  m.def("cconv_geometry(Tensor inp_positions, Tensor out_positions, Tensor extents, Tensor neighbors_index, "
        "Tensor neighbors_row_splits, int[] kernel_size, str interpolation, str mapping, bool align_corners, "
        "str window, bool normalize) -> (Tensor corner_weight, Tensor corner_index)");
  m.def("cconv_geometry_backward(Tensor grad_corner_weight, Tensor inp_positions, Tensor out_positions, "
        "Tensor extents, Tensor neighbors_index, Tensor neighbors_row_splits, int[] kernel_size, "
        "str interpolation, str mapping, bool align_corners, str window, bool normalize) -> "
        "(Tensor grad_inp_positions, Tensor grad_out_positions, Tensor grad_extents)");
  m.def("cconv_apply(Tensor filters, Tensor inp_features, Tensor corner_index, Tensor corner_weight, "
        "Tensor neighbors_index, Tensor neighbors_row_splits, bool bf16=False, Tensor? tap_splits=None, "
        "Tensor? tap_weight=None, Tensor? tap_neighbor=None) -> Tensor");
  m.def("cconv_apply_backward(Tensor grad_out, Tensor filters, Tensor inp_features, Tensor corner_index, "
        "Tensor corner_weight, Tensor neighbors_index, Tensor neighbors_row_splits, bool[3] output_mask, "
        "Tensor? tap_splits=None, Tensor? tap_weight=None, Tensor? tap_neighbor=None) -> "
        "(Tensor grad_filters, Tensor grad_inp_features, Tensor grad_corner_weight)");
  m.def("cconv_apply_antisymmetric(Tensor filters, Tensor inp_features, Tensor out_features, Tensor corner_index, "
        "Tensor corner_weight, Tensor neighbors_index, Tensor neighbors_row_splits) -> Tensor");
  m.def("cconv_apply_antisymmetric_backward(Tensor grad_out, Tensor filters, Tensor inp_features, "
        "Tensor out_features, Tensor corner_index, Tensor corner_weight, Tensor neighbors_index, "
        "Tensor neighbors_row_splits, bool[4] output_mask) -> (Tensor grad_filters, Tensor grad_inp_features, "
        "Tensor grad_out_features, Tensor grad_corner_weight)");
  m.def("cconv_tap_order(Tensor corner_index, Tensor corner_weight, Tensor neighbors_index, "
        "Tensor neighbors_row_splits, int taps) -> (Tensor tap_splits, Tensor tap_weight, Tensor tap_neighbor)");
  m.def("panel_mm(Tensor a, Tensor b, Tensor? c=None, bool avx512=True) -> Tensor");  // cconv/panel_gemm.h
  m.def("panel_mm_bf16(Tensor a, Tensor b) -> Tensor");  // cconv/panel_gemm.h
  m.def("build_info() -> str", &build_info);
  m.def("cpu_features() -> str[]", &cpu_feature_names);  // cpu_features.h
}

}  // namespace lfcc
