// SiLU(LayerNorm(x)) over the last axis as one autograd function, for training on the CPU.
// See norm_silu.rs for why it exists (libtorch's LayerNorm is slow on the short rows of a
// channel LayerNorm) and for the Rust side.
//
// x is [M, C] (f32 or bf16, made contiguous), weight and bias [C] (any float kind). The row
// statistics, the affine map and SiLU run in f32; y has x's kind. Backward recomputes the
// normalized rows from x and the saved per-row mean and 1/std, and returns the gradients of
// x, weight and bias (weight and bias summed over rows in f32, per thread, then added).
//
// Every entry point catches C++ exceptions and returns them as a heap string (NULL on
// success) that the caller frees with lps_norm_silu_free_error.

#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <vector>

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::tensor_list;

// The row kernels, compiled three times: for any x86-64, AVX2 and AVX-512 (picked at run
// time).
namespace generic {
#include "norm_silu_rows.inc"
}  // namespace generic

#pragma GCC push_options
#pragma GCC target("avx2,fma")
namespace avx2 {
#include "norm_silu_rows.inc"
}  // namespace avx2
#pragma GCC pop_options

#pragma GCC push_options
#pragma GCC target("avx512f,avx512bw,avx512vl,avx512dq,fma")
namespace avx512 {
#include "norm_silu_rows.inc"
}  // namespace avx512
#pragma GCC pop_options

enum class Isa { Generic, Avx2, Avx512 };

Isa isa() {
  static const Isa best = [] {
    if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
        __builtin_cpu_supports("avx512vl") && __builtin_cpu_supports("avx512dq")) {
      return Isa::Avx512;
    }
    if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) return Isa::Avx2;
    return Isa::Generic;
  }();
  return best;
}

// Runs `body(S{})` with S the storage of x's kind in the kernels: float for f32, the raw 16
// bits (uint16_t) for bf16.
template <typename Body>
void with_storage(const at::Tensor& x, Body body) {
  if (x.scalar_type() == at::kFloat) {
    body(float{});
  } else if (x.scalar_type() == at::kBFloat16) {
    body(uint16_t{});
  } else {
    TORCH_CHECK(false, "norm_silu: x must be f32 or bf16, got ", x.scalar_type());
  }
}

template <typename S>
void forward_rows(const S* x, const float* g, const float* b, S* y, float* mean, float* rstd,
                  int64_t c, float eps, int64_t begin, int64_t end) {
  switch (isa()) {
    case Isa::Avx512: return avx512::forward_rows(x, g, b, y, mean, rstd, c, eps, begin, end);
    case Isa::Avx2: return avx2::forward_rows(x, g, b, y, mean, rstd, c, eps, begin, end);
    default: return generic::forward_rows(x, g, b, y, mean, rstd, c, eps, begin, end);
  }
}

template <typename S>
void backward_rows(const S* x, const S* gy, const float* g, const float* b, const float* mean,
                   const float* rstd, S* dx, float* dg, float* db, int64_t c, int64_t begin,
                   int64_t end) {
  switch (isa()) {
    case Isa::Avx512:
      return avx512::backward_rows(x, gy, g, b, mean, rstd, dx, dg, db, c, begin, end);
    case Isa::Avx2:
      return avx2::backward_rows(x, gy, g, b, mean, rstd, dx, dg, db, c, begin, end);
    default: return generic::backward_rows(x, gy, g, b, mean, rstd, dx, dg, db, c, begin, end);
  }
}

constexpr int64_t kGrain = 256;

class NormSilu : public torch::autograd::Function<NormSilu> {
 public:
  static at::Tensor forward(AutogradContext* ctx, const at::Tensor& x_in, const at::Tensor& weight,
                            const at::Tensor& bias, double eps) {
    TORCH_CHECK(x_in.dim() == 2, "norm_silu: x must be [M, C], got ", x_in.sizes());
    TORCH_CHECK(x_in.device().is_cpu(), "norm_silu: CPU tensors only");
    const at::Tensor x = x_in.contiguous();
    const int64_t m = x.size(0), c = x.size(1);
    TORCH_CHECK(weight.numel() == c && bias.numel() == c, "norm_silu: weight and bias need ", c,
                " elements");
    const at::Tensor g = weight.to(at::kFloat).contiguous();
    const at::Tensor b = bias.to(at::kFloat).contiguous();
    at::Tensor y = at::empty_like(x);
    at::Tensor mean = at::empty({m}, x.options().dtype(at::kFloat));
    at::Tensor rstd = at::empty({m}, x.options().dtype(at::kFloat));
    with_storage(x, [&](auto tag) {
      using S = decltype(tag);
      const S* xp = static_cast<const S*>(x.const_data_ptr());
      S* yp = static_cast<S*>(y.data_ptr());
      const float* gp = g.const_data_ptr<float>();
      const float* bp = b.const_data_ptr<float>();
      float* mp = mean.data_ptr<float>();
      float* sp = rstd.data_ptr<float>();
      at::parallel_for(0, m, kGrain, [&](int64_t begin, int64_t end) {
        forward_rows(xp, gp, bp, yp, mp, sp, c, static_cast<float>(eps), begin, end);
      });
    });
    ctx->save_for_backward({x, weight, bias, mean, rstd});
    return y;
  }

  static tensor_list backward(AutogradContext* ctx, tensor_list grads) {
    const auto saved = ctx->get_saved_variables();
    const at::Tensor &x = saved[0], &weight = saved[1], &bias = saved[2];
    const at::Tensor &mean = saved[3], &rstd = saved[4];
    const at::Tensor gy = grads[0].to(x.scalar_type()).contiguous();
    const int64_t m = x.size(0), c = x.size(1);
    const at::Tensor g = weight.to(at::kFloat).contiguous();
    const at::Tensor b = bias.to(at::kFloat).contiguous();
    at::Tensor dx = at::empty_like(x);
    const int64_t chunks = std::max<int64_t>(1, (m + kGrain - 1) / kGrain);
    at::Tensor dg_parts = at::zeros({chunks, c}, x.options().dtype(at::kFloat));
    at::Tensor db_parts = at::zeros({chunks, c}, x.options().dtype(at::kFloat));
    with_storage(x, [&](auto tag) {
      using S = decltype(tag);
      const S* xp = static_cast<const S*>(x.const_data_ptr());
      const S* gyp = static_cast<const S*>(gy.const_data_ptr());
      S* dxp = static_cast<S*>(dx.data_ptr());
      const float* gp = g.const_data_ptr<float>();
      const float* bp = b.const_data_ptr<float>();
      const float* mp = mean.const_data_ptr<float>();
      const float* sp = rstd.const_data_ptr<float>();
      float* dgp = dg_parts.data_ptr<float>();
      float* dbp = db_parts.data_ptr<float>();
      // One chunk of kGrain rows per task: each writes its own partial sums.
      at::parallel_for(0, chunks, 1, [&](int64_t first, int64_t last) {
        for (int64_t k = first; k < last; ++k) {
          const int64_t begin = k * kGrain, end = std::min(m, begin + kGrain);
          backward_rows(xp, gyp, gp, bp, mp, sp, dxp, dgp + k * c, dbp + k * c, c, begin, end);
        }
      });
    });
    const at::Tensor dg = dg_parts.sum(0).to(weight.scalar_type());
    const at::Tensor db = db_parts.sum(0).to(bias.scalar_type());
    return {dx, dg, db, at::Tensor()};
  }
};

char* error_string(const char* what) {
  char* copy = static_cast<char*>(std::malloc(std::strlen(what) + 1));
  if (copy != nullptr) std::strcpy(copy, what);
  return copy;
}

}  // namespace

extern "C" {

// *out = a new tensor handle holding SiLU(LayerNorm(x) * weight + bias) (the tensors are the
// at::Tensor handles tch passes, `torch::Tensor*`).
char* lps_norm_silu(at::Tensor** out, const at::Tensor* x, const at::Tensor* weight,
                    const at::Tensor* bias, double eps) {
  try {
    *out = new at::Tensor(NormSilu::apply(*x, *weight, *bias, eps));
    return nullptr;
  } catch (const std::exception& e) {
    return error_string(e.what());
  }
}

void lps_norm_silu_free_error(char* error) { std::free(error); }
}
