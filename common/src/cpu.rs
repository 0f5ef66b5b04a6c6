//! What this CPU is and can do, read once from `/proc/cpuinfo`: the model name every reported
//! figure carries, and the matrix/vector features the learner's precision choice depends on.
//!
//! Machines of one kind differ (an Intel Xeon with AMX-BF16 next to an AMD EPYC with AVX2 only),
//! so nothing here is assumed: a field is set only when the kernel reports the flag.

use std::sync::OnceLock;

/// The CPU of this machine, as the kernel reports it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CpuInfo {
    /// `model name` of the first processor, e.g. `Intel(R) Xeon(R) Platinum 8481C`.
    pub model: String,
    /// Logical processors listed.
    pub logical: usize,
    /// Advanced Matrix Extensions with bf16 tiles (`amx_bf16`): the fast bf16 matmul path.
    pub amx_bf16: bool,
    /// AVX-512 bf16 dot products (`avx512_bf16`).
    pub avx512_bf16: bool,
    /// AVX-512 foundation (`avx512f`).
    pub avx512f: bool,
    /// AVX2 with FMA.
    pub avx2_fma: bool,
    /// Current clock of the first processor (`cpu MHz`), if listed.
    pub mhz: Option<f64>,
}

impl CpuInfo {
    /// Parses the text of `/proc/cpuinfo` (only the first processor's flags are read).
    pub fn parse(text: &str) -> CpuInfo {
        let mut info = CpuInfo::default();
        let mut flags: Option<&str> = None;
        for line in text.lines() {
            let Some((key, value)) = line.split_once(':') else { continue };
            let (key, value) = (key.trim(), value.trim());
            match key {
                "processor" => info.logical += 1,
                "model name" if info.model.is_empty() => info.model = value.to_string(),
                "flags" if flags.is_none() => flags = Some(value),
                "cpu MHz" if info.mhz.is_none() => info.mhz = value.parse().ok(),
                _ => {}
            }
        }
        let has = |f: &str| flags.is_some_and(|all| all.split_whitespace().any(|x| x == f));
        info.amx_bf16 = has("amx_bf16") && has("amx_tile");
        info.avx512_bf16 = has("avx512_bf16");
        info.avx512f = has("avx512f");
        info.avx2_fma = has("avx2") && has("fma");
        if info.model.is_empty() {
            info.model = "unknown CPU".to_string();
        }
        info
    }

    /// The widest vector/matrix unit, for reports: `AMX-BF16`, `AVX512-BF16`, `AVX-512`, `AVX2` or
    /// `baseline`.
    pub fn best_unit(&self) -> &'static str {
        if self.amx_bf16 {
            "AMX-BF16"
        } else if self.avx512_bf16 {
            "AVX512-BF16"
        } else if self.avx512f {
            "AVX-512"
        } else if self.avx2_fma {
            "AVX2"
        } else {
            "baseline"
        }
    }

    /// `model (unit, N logical CPUs)`: the line every benchmark and race prints.
    pub fn describe(&self) -> String {
        format!("{} ({}, {} logical CPUs)", self.model, self.best_unit(), self.logical)
    }

    /// Peak bf16 FLOP/s of one core's AMX unit (1,024 FLOP per cycle: one 16×16×32 tile
    /// multiply-accumulate every 16 cycles) at the listed clock, if the CPU has AMX-BF16.
    pub fn amx_peak_flops_per_core(&self) -> Option<f64> {
        (self.amx_bf16).then_some(())?;
        self.mhz.map(|mhz| 1024.0 * mhz * 1e6)
    }
}

/// Memory the kernel says is available for new allocations (`MemAvailable` of `/proc/meminfo`,
/// bytes), if it says.
pub fn mem_available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

/// This machine's CPU (read once; an unreadable `/proc/cpuinfo` gives an unknown CPU with no
/// features, so nothing fast is chosen by accident).
pub fn this_cpu() -> &'static CpuInfo {
    static CPU: OnceLock<CpuInfo> = OnceLock::new();
    CPU.get_or_init(|| std::fs::read_to_string("/proc/cpuinfo").map(|t| CpuInfo::parse(&t)).unwrap_or_default())
}

#[cfg(test)]
mod tests {
    use super::*;

    const XEON: &str = "processor\t: 0\nvendor_id\t: GenuineIntel\nmodel name\t: Intel(R) Xeon(R) Processor\n\
cpu MHz\t\t: 2100.000\nflags\t\t: fpu sse avx2 fma avx512f avx512_bf16 amx_bf16 amx_tile amx_int8\n\n\
processor\t: 1\nmodel name\t: Intel(R) Xeon(R) Processor\nflags\t\t: fpu\n";
    const EPYC: &str = "processor\t: 0\nmodel name\t: AMD EPYC 7B13\nflags\t\t: fpu sse avx avx2 fma\n";

    #[test]
    fn parses_model_features_and_count() {
        let x = CpuInfo::parse(XEON);
        assert_eq!(x.model, "Intel(R) Xeon(R) Processor");
        assert_eq!(x.logical, 2);
        assert!(x.amx_bf16 && x.avx512_bf16 && x.avx512f && x.avx2_fma);
        assert_eq!(x.best_unit(), "AMX-BF16");
        assert_eq!(x.mhz, Some(2100.0));
        assert!((x.amx_peak_flops_per_core().unwrap_or(0.0) - 2.1504e12).abs() < 1e6);
        let e = CpuInfo::parse(EPYC);
        assert!(!e.amx_bf16 && !e.avx512_bf16 && !e.avx512f && e.avx2_fma);
        assert_eq!((e.best_unit(), e.amx_peak_flops_per_core()), ("AVX2", None));
        assert!(e.describe().starts_with("AMD EPYC 7B13 (AVX2, 1 logical"));
    }

    #[test]
    fn a_flag_must_match_a_whole_word_and_unknown_input_has_no_features() {
        let c = CpuInfo::parse("model name: X\nflags: amx_bf16x avx2\n");
        assert!(!c.amx_bf16 && !c.avx2_fma);
        let u = CpuInfo::parse("");
        assert_eq!((u.model.as_str(), u.best_unit()), ("unknown CPU", "baseline"));
    }
}
