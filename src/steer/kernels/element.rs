//! The element types the kernels read and write (f32, bf16 bits) and the multiply-add choice
//! (fused where the CPU has FMA).

/// An element type the kernels read and write: f32, or bf16 stored as its 16 bits.
pub trait Element: Copy + Send + Sync + 'static {
    /// The value as f32.
    fn load(self) -> f32;
    /// The nearest representable value (round to nearest, ties to even; NaN stays NaN).
    fn store(value: f32) -> Self;
    /// The slice itself where the elements are f32 (so a kernel can work on it in place
    /// instead of copying it to a scratch row), else `None`.
    fn as_f32_mut(slice: &mut [Self]) -> Option<&mut [f32]>;
}

impl Element for f32 {
    #[inline(always)]
    fn load(self) -> f32 {
        self
    }
    #[inline(always)]
    fn store(value: f32) -> Self {
        value
    }
    #[inline(always)]
    fn as_f32_mut(slice: &mut [Self]) -> Option<&mut [f32]> {
        Some(slice)
    }
}

/// A bfloat16 value: the upper 16 bits of an f32 (libtorch's `BFloat16` layout).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(transparent)]
pub struct Bf16(pub u16);

impl Element for Bf16 {
    #[inline(always)]
    fn load(self) -> f32 {
        f32::from_bits((self.0 as u32) << 16)
    }
    #[inline(always)]
    fn store(value: f32) -> Self {
        // Integer-only, so it vectorizes: round to nearest even, quiet NaNs stay NaN.
        let bits = value.to_bits();
        let rounded = bits.wrapping_add(0x7fff + ((bits >> 16) & 1)) >> 16;
        let is_nan = (bits & 0x7fff_ffff) > 0x7f80_0000;
        Bf16(if is_nan {
            (bits >> 16) | 0x0040
        } else {
            rounded
        } as u16)
    }
    #[inline(always)]
    fn as_f32_mut(_: &mut [Self]) -> Option<&mut [f32]> {
        None
    }
}

/// How `a * b + c` is computed: one fused instruction where the CPU has FMA (the AVX2 and
/// AVX-512 variants), a multiply and an add elsewhere (where `f32::mul_add` would be a slow
/// software call).
pub trait MulAdd {
    /// `a * b + c`.
    fn mul_add(a: f32, b: f32, c: f32) -> f32;
}

/// [`MulAdd`] as one fused multiply-add.
#[derive(Debug, Clone, Copy)]
pub struct Fused;

impl MulAdd for Fused {
    #[inline(always)]
    fn mul_add(a: f32, b: f32, c: f32) -> f32 {
        a.mul_add(b, c)
    }
}

/// [`MulAdd`] as a multiply then an add.
#[derive(Debug, Clone, Copy)]
pub struct Separate;

impl MulAdd for Separate {
    #[inline(always)]
    fn mul_add(a: f32, b: f32, c: f32) -> f32 {
        a * b + c
    }
}
