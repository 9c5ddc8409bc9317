// The row kernels of norm_silu.cpp, included once per instruction set (inside a namespace and,
// for AVX-512, a `#pragma GCC target`). Storage S is float (f32) or uint16_t (bf16 bits).
// Loops over a row are written so the compiler vectorizes them (`omp simd`, compiled with
// -fopenmp-simd); exp is a polynomial that vectorizes, not libm's.

inline float to_float(float v) { return v; }
inline float to_float(uint16_t v) {
  const uint32_t bits = static_cast<uint32_t>(v) << 16;
  float f;
  std::memcpy(&f, &bits, sizeof f);
  return f;
}
inline void store(float* p, float v) { *p = v; }
// Round to nearest even, as libtorch's float -> bf16 conversion does for finite values (a NaN
// whose payload sits in the low 16 bits alone would round to infinity; libtorch keeps it NaN).
inline void store(uint16_t* p, float v) {
  uint32_t bits;
  std::memcpy(&bits, &v, sizeof bits);
  bits += 0x7fffu + ((bits >> 16) & 1u);
  *p = static_cast<uint16_t>(bits >> 16);
}

// e^x for x in [-87, 88] (clamped): x = k ln2 + r, e^r by a degree-6 Taylor polynomial on
// |r| <= ln2 / 2 (relative error below 2e-7), times 2^k built from the exponent bits.
inline float exp_approx(float x) {
  x = x < -87.f ? -87.f : (x > 88.f ? 88.f : x);
  // Round to nearest by truncation of a positive shift (vectorizes without libm's floor).
  const float k = static_cast<float>(static_cast<int32_t>(x * 1.44269504088896341f + 126.5f)) - 126.f;
  const float r = x - k * 0.693145751953125f - k * 1.428606765330187e-06f;
  float p = 1.f / 720.f;
  p = p * r + 1.f / 120.f;
  p = p * r + 1.f / 24.f;
  p = p * r + 1.f / 6.f;
  p = p * r + 0.5f;
  p = p * r + 1.f;
  p = p * r + 1.f;
  const int32_t bits = (static_cast<int32_t>(k) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof scale);
  return p * scale;
}

// The sum of t[0..c), destroying t: a tree of halvings when the length is a power of two known
// at compile time (log2 Kc dependent vector adds instead of a chain of Kc scalar ones), else
// a plain loop.
template <int Kc>
inline float row_sum(float* t, int64_t c) {
  if constexpr (Kc > 0 && (Kc & (Kc - 1)) == 0) {
    for (int w = Kc / 2; w >= 1; w /= 2) {
#pragma omp simd
      for (int j = 0; j < w; ++j) t[j] += t[j + w];
    }
    return t[0];
  } else {
    float sum = 0.f;
    for (int64_t j = 0; j < c; ++j) sum += t[j];
    return sum;
  }
}

// Kc > 0: rows of exactly Kc values, known at compile time (the loops unroll into whole
// vectors); Kc = 0: rows of `c_runtime` values.
template <int Kc, typename S>
void forward_rows_of(const S* x, const float* g, const float* b, S* y, float* mean, float* rstd,
                     int64_t c_runtime, float eps, int64_t begin, int64_t end) {
  const int64_t c = Kc > 0 ? Kc : c_runtime;
  std::vector<float> row(c), scratch(c);
  float* v = row.data();
  float* t = scratch.data();
  for (int64_t r = begin; r < end; ++r) {
    const S* xr = x + r * c;
#pragma omp simd
    for (int64_t j = 0; j < c; ++j) {
      v[j] = to_float(xr[j]);
      t[j] = v[j];
    }
    const float m = row_sum<Kc>(t, c) / c;
#pragma omp simd
    for (int64_t j = 0; j < c; ++j) {
      const float d = v[j] - m;
      t[j] = d * d;
    }
    const float s = 1.f / std::sqrt(row_sum<Kc>(t, c) / c + eps);
    mean[r] = m;
    rstd[r] = s;
    S* yr = y + r * c;
#pragma omp simd
    for (int64_t j = 0; j < c; ++j) {
      const float a = (v[j] - m) * s * g[j] + b[j];
      store(yr + j, a / (1.f + exp_approx(-a)));
    }
  }
}

template <int Kc, typename S>
void backward_rows_of(const S* x, const S* gy, const float* g, const float* b, const float* mean,
                      const float* rstd, S* dx, float* dg, float* db, int64_t c_runtime,
                      int64_t begin, int64_t end) {
  const int64_t c = Kc > 0 ? Kc : c_runtime;
  std::vector<float> xhat_row(c), dxhat_row(c), scratch_d(c), scratch_dx(c);
  float* xhat = xhat_row.data();
  float* dxhat = dxhat_row.data();
  float* td = scratch_d.data();
  float* tdx = scratch_dx.data();
  for (int64_t r = begin; r < end; ++r) {
    const S* xr = x + r * c;
    const S* gr = gy + r * c;
    const float m = mean[r], s = rstd[r];
#pragma omp simd
    for (int64_t j = 0; j < c; ++j) {
      xhat[j] = (to_float(xr[j]) - m) * s;
      const float a = xhat[j] * g[j] + b[j];
      const float sig = 1.f / (1.f + exp_approx(-a));
      const float da = to_float(gr[j]) * sig * (1.f + a * (1.f - sig));
      dg[j] += da * xhat[j];
      db[j] += da;
      dxhat[j] = da * g[j];
      td[j] = dxhat[j];
      tdx[j] = dxhat[j] * xhat[j];
    }
    const float mean_d = row_sum<Kc>(td, c) / c, mean_dx = row_sum<Kc>(tdx, c) / c;
    S* dr = dx + r * c;
#pragma omp simd
    for (int64_t j = 0; j < c; ++j) {
      store(dr + j, s * (dxhat[j] - mean_d - xhat[j] * mean_dx));
    }
  }
}

template <typename S>
void forward_rows(const S* x, const float* g, const float* b, S* y, float* mean, float* rstd,
                  int64_t c, float eps, int64_t begin, int64_t end) {
  switch (c) {
    case 16: return forward_rows_of<16>(x, g, b, y, mean, rstd, c, eps, begin, end);
    case 32: return forward_rows_of<32>(x, g, b, y, mean, rstd, c, eps, begin, end);
    case 64: return forward_rows_of<64>(x, g, b, y, mean, rstd, c, eps, begin, end);
    case 128: return forward_rows_of<128>(x, g, b, y, mean, rstd, c, eps, begin, end);
    default: return forward_rows_of<0>(x, g, b, y, mean, rstd, c, eps, begin, end);
  }
}

template <typename S>
void backward_rows(const S* x, const S* gy, const float* g, const float* b, const float* mean,
                   const float* rstd, S* dx, float* dg, float* db, int64_t c, int64_t begin,
                   int64_t end) {
  switch (c) {
    case 16: return backward_rows_of<16>(x, gy, g, b, mean, rstd, dx, dg, db, c, begin, end);
    case 32: return backward_rows_of<32>(x, gy, g, b, mean, rstd, dx, dg, db, c, begin, end);
    case 64: return backward_rows_of<64>(x, gy, g, b, mean, rstd, dx, dg, db, c, begin, end);
    case 128: return backward_rows_of<128>(x, gy, g, b, mean, rstd, dx, dg, db, c, begin, end);
    default: return backward_rows_of<0>(x, gy, g, b, mean, rstd, dx, dg, db, c, begin, end);
  }
}
