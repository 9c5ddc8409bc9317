// C ABI over libtorch's batch-reduce GEMM (at::native::cpublas::brgemm, oneDNN's brgemm
// micro-kernel: AMX tiles where the CPU has them) for the fused CPU rollout. See brgemm.rs.
//
// Every entry point catches C++ exceptions and returns them as a heap string (NULL on
// success) that the caller frees with lps_brgemm_free_error.

#include <ATen/native/CPUBlas.h>

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <exception>

namespace cpublas = at::native::cpublas;

static char* error_string(const char* what) {
  char* copy = static_cast<char*>(std::malloc(std::strlen(what) + 1));
  if (copy != nullptr) std::strcpy(copy, what);
  return copy;
}

extern "C" {

// 1 where libtorch can pack bf16 weights for the micro-kernel (its CPU has the instructions).
int lps_brgemm_bf16_available() {
  try {
    return cpublas::could_pack(at::kBFloat16) ? 1 : 0;
  } catch (...) {
    return 0;
  }
}

// Packs the K x `width` bf16 block at `in` (row stride `ld_in` elements) into the layout the
// micro-kernel reads (`width` must be 16, 32, 48 or 64; `out` holds K x width elements).
char* lps_brgemm_pack_bf16(int64_t k, int64_t width, int64_t ld_in, const void* in, void* out) {
  try {
    cpublas::pack(k, width, ld_in, width, at::kBFloat16, at::kBFloat16, in, out);
    return nullptr;
  } catch (const std::exception& e) {
    return error_string(e.what());
  } catch (...) {
    return error_string("unknown C++ exception in cpublas::pack");
  }
}

// C[m, n] (f32, row stride ld_c) = A[m, k] (bf16, row stride ld_a) x packed B (+ C if add_c).
char* lps_brgemm_bf16(int64_t m, int64_t n, int64_t k, int64_t ld_a, int64_t ld_b, int64_t ld_c, int add_c, const void* a, const void* b, float* c) {
  try {
    cpublas::brgemm(m, n, k, ld_a, ld_b, ld_c, add_c != 0, static_cast<const at::BFloat16*>(a), static_cast<const at::BFloat16*>(b), c, true);
    return nullptr;
  } catch (const std::exception& e) {
    return error_string(e.what());
  } catch (...) {
    return error_string("unknown C++ exception in cpublas::brgemm");
  }
}

// Releases the micro-kernel's hardware state (the AMX tile configuration) on this thread.
void lps_brgemm_release() {
  try {
    cpublas::brgemm_release(true);
  } catch (...) {
  }
}

void lps_brgemm_free_error(char* error) { std::free(error); }

}  // extern "C"
