// Top-k selection for XLA on the CPU, called through jax.ffi (mhekf_jax/native/__init__.py, used by mhekf_jax/core/topk.py).
//
// Returns exactly the indices of `lax.top_k` (XLA's TopK): descending in the total order of
// the floats (-NaN < -inf < ... < -0.0 < +0.0 < ... < +inf < +NaN), lower index first among
// equal values. XLA's CPU TopK runs a std::partial_sort over indices with a data-dependent
// comparator; this kernel instead packs (ordered value, reversed index) into one unsigned
// integer key, so every comparison is a single branch-free integer compare and no two keys
// are equal. It then
//   1. picks a pivot from an evenly spaced sample of 128 keys, a little past the rank where the
//      k-th largest is expected (Floyd-Rivest style),
//   2. keeps only keys at or above the pivot (branch-free compaction); if fewer than k are
//      left, the pivot was too high and the whole row is used instead (still exact),
//   3. nth_element of the k largest on that short list, then their order: by counting, for
//      each, the keys above it (branch-free, vectorised; k <= 128, float32) or by a sort.
// Only the indices come back; the caller gathers the values, so gradients flow through JAX.

#include <algorithm>
#include <vector>

#include "select.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

using mhekf::KeyOf;
using mhekf::TopKRow;

constexpr int64_t kMinElementsPerTask = 16384;

template <typename Float, ffi::DataType DT>
ffi::Error TopKImpl(ffi::ThreadPool pool, ffi::Buffer<DT> x,
                    ffi::ResultBuffer<ffi::S32> indices) {
  const auto in_dims = x.dimensions();
  const auto out_dims = indices->dimensions();
  if (in_dims.size() == 0 || in_dims.size() != out_dims.size()) {
    return ffi::Error::InvalidArgument("mhekf top_k: input and output ranks differ");
  }
  const int64_t n = in_dims.back();
  const int64_t k = out_dims.back();
  if (k < 1 || k > n || n > 0x7FFFFFFF) {
    return ffi::Error::InvalidArgument("mhekf top_k: need 1 <= k <= n < 2^31");
  }
  const int64_t rows = static_cast<int64_t>(x.element_count()) / n;
  const Float* data = x.typed_data();
  int32_t* out = indices->typed_data();
  const int64_t helpers = std::min<int64_t>(pool.num_threads(),
                                            rows * n / kMinElementsPerTask);
  mhekf::ForEachRow(pool, rows, helpers, [=](int64_t r) {
    thread_local std::vector<typename KeyOf<Float>::type> scratch;
    TopKRow<Float>(data + r * n, n, k, out + r * k, scratch);
  });
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(MhekfTopKF32, (TopKImpl<float, ffi::F32>),
                              ffi::Ffi::Bind().Ctx<ffi::ThreadPool>().Arg<ffi::Buffer<ffi::F32>>().Ret<ffi::Buffer<ffi::S32>>());
XLA_FFI_DEFINE_HANDLER_SYMBOL(MhekfTopKF64, (TopKImpl<double, ffi::F64>),
                              ffi::Ffi::Bind().Ctx<ffi::ThreadPool>().Arg<ffi::Buffer<ffi::F64>>().Ret<ffi::Buffer<ffi::S32>>());
