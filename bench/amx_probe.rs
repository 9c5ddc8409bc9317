//! AMX throughput probe (issue 10, third pass): how fast this CPU runs `tdpbf16ps` alone and
//! with tile loads between, which bounds any hand-written AMX GEMM (BENCHMARKS.md "Issue 10,
//! third pass"). Standalone, no crates: `rustc -O bench/amx_probe.rs -o /tmp/amx_probe &&
//! /tmp/amx_probe` (x86-64 Linux with AMX; it asks the kernel for the tile state first).
//! Each line: nanoseconds per 16x16x32 bf16 tile product and the GFLOP/s that makes.

use std::arch::asm;
use std::time::Instant;
#[repr(C, align(64))] struct Cfg([u8;64]);
fn main(){
 unsafe { let r = libc_syscall(158, 0x1023, 18); println!("prctl {r}"); }
 let mut c=[0u8;64]; c[0]=1; for t in 0..8 { c[16+2*t]=64; c[48+t]=16; } let cfg=Cfg(c);
 let buf=vec![0u16; 8*512];
 unsafe { asm!("ldtilecfg [{}]", in(reg) cfg.0.as_ptr());
  asm!("tileloadd tmm4, [{p} + {s}*1]","tileloadd tmm5, [{p} + {s}*1]","tileloadd tmm6, [{p} + {s}*1]","tileloadd tmm7, [{p} + {s}*1]","tilezero tmm0","tilezero tmm1","tilezero tmm2","tilezero tmm3", p=in(reg) buf.as_ptr(), s=in(reg) 64usize); }
 for _ in 0..3 {
 let n=200_000usize; let t=Instant::now();
 for _ in 0..n { unsafe { asm!("tdpbf16ps tmm0, tmm4, tmm6","tdpbf16ps tmm1, tmm4, tmm7","tdpbf16ps tmm2, tmm5, tmm6","tdpbf16ps tmm3, tmm5, tmm7"); } }
 let d=t.elapsed().as_secs_f64(); println!("tdp only: {:.2} ns per tdp, {:.0} GFLOP/s", d/(4*n) as f64*1e9, (4*n) as f64*16384.0/d/1e9);
 let t=Instant::now();
 for _ in 0..n { unsafe { asm!("tdpbf16ps tmm0, tmm4, tmm6","tdpbf16ps tmm1, tmm4, tmm7","tdpbf16ps tmm2, tmm5, tmm6","tdpbf16ps tmm3, tmm5, tmm7","tdpbf16ps tmm0, tmm4, tmm6","tdpbf16ps tmm1, tmm4, tmm7","tdpbf16ps tmm2, tmm5, tmm6","tdpbf16ps tmm3, tmm5, tmm7"); } }
 let d=t.elapsed().as_secs_f64(); println!("tdp x8: {:.2} ns per tdp", d/(8*n) as f64*1e9);
 let p2 = unsafe { buf.as_ptr().add(512) }; let p3 = unsafe { buf.as_ptr().add(1024) }; let p4 = unsafe { buf.as_ptr().add(1536) };
 let t=Instant::now();
 for _ in 0..n { unsafe { asm!("tileloadd tmm4, [{p} + {s}*1]","tileloadd tmm6, [{q} + {s}*1]","tileloadd tmm7, [{r} + {s}*1]","tdpbf16ps tmm0, tmm4, tmm6","tdpbf16ps tmm1, tmm4, tmm7",
   "tileloadd tmm5, [{u} + {s}*1]","tileloadd tmm2, [{q} + {s}*1]","tileloadd tmm3, [{r} + {s}*1]","tdpbf16ps tmm0, tmm5, tmm2","tdpbf16ps tmm1, tmm5, tmm3", p=in(reg) buf.as_ptr(), q=in(reg) p2, r=in(reg) p3, u=in(reg) p4, s=in(reg) 64usize); } }
 let d=t.elapsed().as_secs_f64(); println!("1x2 double-buffered (L1): {:.2} ns per tdp, {:.0} GFLOP/s", d/(4*n) as f64*1e9, (4*n) as f64*16384.0/d/1e9);
 let t=Instant::now();
 for _ in 0..n { unsafe { asm!("tileloadd tmm4, [{p} + {s}*1]","tdpbf16ps tmm0, tmm4, tmm6","tdpbf16ps tmm1, tmm4, tmm7","tileloadd tmm5, [{u} + {s}*1]","tdpbf16ps tmm2, tmm5, tmm6","tdpbf16ps tmm3, tmm5, tmm7", p=in(reg) buf.as_ptr(), u=in(reg) p4, s=in(reg) 64usize); } }
 let d=t.elapsed().as_secs_f64(); println!("only A reloaded, 2 loads per 4 tdp: {:.2} ns per tdp", d/(4*n) as f64*1e9);
 let t=Instant::now();
 for _ in 0..n { unsafe { asm!("tileloadd tmm4, [{p} + {s}*1]","tdpbf16ps tmm0, tmm4, tmm6","tdpbf16ps tmm1, tmm4, tmm7", p=in(reg) buf.as_ptr(), s=in(reg) 64usize); } }
 let d=t.elapsed().as_secs_f64(); println!("one load per 2 tdp, same reg: {:.2} ns per tdp", d/(2*n) as f64*1e9);
 let t=Instant::now();
 for _ in 0..n { unsafe { asm!("tileloadd tmm4, [{p} + {s}*1]","tileloadd tmm6, [{p} + {s}*1]","tdpbf16ps tmm0, tmm4, tmm6","tileloadd tmm7, [{p} + {s}*1]","tdpbf16ps tmm1, tmm4, tmm7","tileloadd tmm5, [{p} + {s}*1]","tdpbf16ps tmm2, tmm5, tmm6","tdpbf16ps tmm3, tmm5, tmm7", p=in(reg) buf.as_ptr(), s=in(reg) 64usize); } }
 let d=t.elapsed().as_secs_f64(); println!("with 4 loads (L1): {:.2} ns per tdp, {:.0} GFLOP/s", d/(4*n) as f64*1e9, (4*n) as f64*16384.0/d/1e9);
 }
}
unsafe extern "C" { fn syscall(n: i64, ...) -> i64; }
unsafe fn libc_syscall(n: i64, a: i64, b: i64) -> i64 { unsafe { syscall(n, a, b) } }
