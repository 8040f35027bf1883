// Top-k selection on packed integer keys (the kernel of topk.cc).
// See topk.cc for the method; everything here is header-only.

#ifndef MHEKF_SELECT_H_
#define MHEKF_SELECT_H_

#include <algorithm>
#include <atomic>
#include <memory>
#include <thread>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <functional>
#include <vector>

namespace mhekf {
namespace {  // internal linkage: each kernel's translation unit has its own copy

// Unsigned key whose order is the total order of the float, as XLA compares them.
inline uint32_t OrderedBits(float v) {
  uint32_t x;
  std::memcpy(&x, &v, sizeof x);
  return (x & 0x80000000u) ? ~x : (x | 0x80000000u);
}

inline uint64_t OrderedBits(double v) {
  uint64_t x;
  std::memcpy(&x, &v, sizeof x);
  return (x & 0x8000000000000000ull) ? ~x : (x | 0x8000000000000000ull);
}

template <typename Float> struct KeyOf;
template <> struct KeyOf<float> { using type = uint64_t; };
template <> struct KeyOf<double> { using type = unsigned __int128; };

template <typename Float>
inline typename KeyOf<Float>::type MakeKey(Float v, uint32_t i) {
  using Key = typename KeyOf<Float>::type;
  return (static_cast<Key>(OrderedBits(v)) << 32) | static_cast<Key>(0xFFFFFFFFu - i);
}

template <typename Key>
inline int32_t IndexOf(Key key) {
  return static_cast<int32_t>(0xFFFFFFFFu - static_cast<uint32_t>(key));
}

// Keys of a whole row. On x86-64 Linux the compiler builds AVX-512, AVX2 and plain versions
// and the loader picks the one this CPU has (a build made on one machine runs on another).
// setup.py rebuilds with MHEKF_NO_CLONES
// where the toolchain cannot (no ifunc support, say).
#if defined(__x86_64__) && defined(__linux__) && defined(__GNUC__) && !defined(MHEKF_NO_CLONES)
#define MHEKF_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define MHEKF_CLONES
#endif

MHEKF_CLONES void MakeKeys(const float* values, int64_t n, uint64_t* keys) {
  for (int64_t i = 0; i < n; ++i) keys[i] = MakeKey(values[i], static_cast<uint32_t>(i));
}

MHEKF_CLONES void MakeKeys(const double* values, int64_t n, unsigned __int128* keys) {
  for (int64_t i = 0; i < n; ++i) keys[i] = MakeKey(values[i], static_cast<uint32_t>(i));
}

// out[r] = index of the key with r larger keys, for k distinct keys: k^2 compares, no branches.
MHEKF_CLONES void OrderByCounting(const uint64_t* keys, int64_t k, int32_t* out,
                                  int64_t* signed_keys) {
  for (int64_t i = 0; i < k; ++i) {  // signed compare, same order (SIMD has no unsigned one)
    signed_keys[i] = static_cast<int64_t>(keys[i] ^ 0x8000000000000000ull);
  }
  for (int64_t i = 0; i < k; ++i) {
    const int64_t x = signed_keys[i];
    int64_t larger = 0;
    for (int64_t j = 0; j < k; ++j) larger += signed_keys[j] > x;
    out[larger] = IndexOf(keys[i]);
  }
}

constexpr int64_t kMaxCountingK = 128;

template <typename Key>
void OrderTopK(Key* list, int64_t k, int32_t* out, int64_t* signed_keys) {
  if constexpr (sizeof(Key) == 8) {
    if (k <= kMaxCountingK) {
      OrderByCounting(list, k, out, signed_keys);
      return;
    }
  }
  std::sort(list, list + k, std::greater<Key>());
  for (int64_t j = 0; j < k; ++j) out[j] = IndexOf(list[j]);
}

template <typename Float>
void TopKRow(const Float* values, int64_t n, int64_t k, int32_t* out,
             std::vector<typename KeyOf<Float>::type>& scratch) {
  using Key = typename KeyOf<Float>::type;
  constexpr int64_t kSample = 128;
  // keys, the short list, the sample's largest, and room for the signed keys of the k
  scratch.resize(2 * n + kSample + (k * 8 + sizeof(Key) - 1) / sizeof(Key));
  Key* keys = scratch.data();
  Key* kept = keys + n;
  Key* best = kept + n;
  int64_t* signed_keys = reinterpret_cast<int64_t*>(best + kSample);
  MakeKeys(values, n, keys);
  Key* list = keys;
  int64_t count = n;
  if (n > 2 * k && n > 2 * kSample) {
    // Pivot from an evenly spaced sample, at a rank a few standard deviations past the k-th
    // expected, so that usually at least k keys are at or above it (else: the whole row).
    const double expected = static_cast<double>(k) * kSample / n;
    const int64_t rank = static_cast<int64_t>(expected + 2.0 * std::sqrt(expected) + 2.0);
    if (rank < kSample) {
      // The rank + 1 largest of the sample, kept sorted by insertion (most samples fall below
      // the smallest kept one and cost one compare).
      int64_t held = 0;
      for (int64_t j = 0; j < kSample; ++j) {
        const Key s = keys[j * n / kSample];
        if (held <= rank) {
          ++held;
        } else if (!(s > best[rank])) {
          continue;
        }
        int64_t p = held - 1;
        while (p > 0 && best[p - 1] < s) {
          best[p] = best[p - 1];
          --p;
        }
        best[p] = s;
      }
      const Key pivot = best[rank];
      int64_t above = 0;
      for (int64_t i = 0; i < n; ++i) {  // branch-free compaction
        kept[above] = keys[i];
        above += keys[i] >= pivot;
      }
      if (above >= k) {
        list = kept;
        count = above;
      }
    }
  }
  if (count > k) std::nth_element(list, list + (k - 1), list + count, std::greater<Key>());
  OrderTopK(list, k, out, signed_keys);
}


// Rows shared out through an atomic counter: the calling thread and up to `helpers` pool
// tasks each claim rows until none are left. The caller then waits only for rows already
// claimed (being worked on right now), never for a task that has not started, so a busy pool
// cannot deadlock it; a task that starts late finds no rows and leaves (the shared counters
// outlive the call for it, and `row` is never called then).
struct RowWork {
  std::atomic<int64_t> next{0};
  std::atomic<int64_t> done{0};
};

template <typename Pool, typename RowFn>
void ForEachRow(Pool& pool, int64_t rows, int64_t helpers, RowFn row) {
  auto run = [rows, row](RowWork& work) {
    for (int64_t i; (i = work.next.fetch_add(1)) < rows;) {
      row(i);
      work.done.fetch_add(1, std::memory_order_release);
    }
  };
  if (helpers < 1 || rows < 2) {
    RowWork work;
    run(work);
    return;
  }
  auto work = std::make_shared<RowWork>();
  for (int64_t t = 0; t < helpers; ++t) pool.Schedule([work, run] { run(*work); });
  run(*work);
  while (work->done.load(std::memory_order_acquire) < rows) std::this_thread::yield();
}

}  // namespace
}  // namespace mhekf

#endif  // MHEKF_SELECT_H_
