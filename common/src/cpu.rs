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
    /// `vendor_id`, e.g. `GenuineIntel`, `AuthenticAMD`.
    pub vendor: String,
    /// `cpu family` and `model` of the first processor, if listed.
    pub family_model: Option<(u32, u32)>,
}

impl CpuInfo {
    /// Parses the text of `/proc/cpuinfo` (only the first processor's flags are read).
    pub fn parse(text: &str) -> CpuInfo {
        let mut info = CpuInfo::default();
        let mut flags: Option<&str> = None;
        let (mut family, mut model): (Option<u32>, Option<u32>) = (None, None);
        for line in text.lines() {
            let Some((key, value)) = line.split_once(':') else { continue };
            let (key, value) = (key.trim(), value.trim());
            match key {
                "processor" => info.logical += 1,
                "model name" if info.model.is_empty() => info.model = value.to_string(),
                "flags" if flags.is_none() => flags = Some(value),
                "cpu MHz" if info.mhz.is_none() => info.mhz = value.parse().ok(),
                "vendor_id" if info.vendor.is_empty() => info.vendor = value.to_string(),
                "cpu family" if family.is_none() => family = value.parse().ok(),
                "model" if model.is_none() => model = value.parse().ok(),
                _ => {}
            }
        }
        let has = |f: &str| flags.is_some_and(|all| all.split_whitespace().any(|x| x == f));
        info.amx_bf16 = has("amx_bf16") && has("amx_tile");
        info.avx512_bf16 = has("avx512_bf16");
        info.avx512f = has("avx512f");
        info.avx2_fma = has("avx2") && has("fma");
        info.family_model = family.zip(model);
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

    /// `model (family F model M, unit, N logical CPUs)`: the line every benchmark, race and run
    /// summary prints. The family and model tell apart CPUs a hypervisor lists under one name
    /// (an "AMD EPYC" may be a Zen 3, 4 or 5); they are left out when `/proc/cpuinfo` has none.
    pub fn describe(&self) -> String {
        let fm = self.family_model.map(|(f, m)| format!("family {f} model {m}, ")).unwrap_or_default();
        format!("{} ({fm}{}, {} logical CPUs)", self.model, self.best_unit(), self.logical)
    }

    /// Peak bf16 FLOP/s of one core's AMX unit (1,024 FLOP per cycle: one 16×16×32 tile
    /// multiply-accumulate every 16 cycles) at the listed clock, if the CPU has AMX-BF16.
    pub fn amx_peak_flops_per_core(&self) -> Option<f64> {
        (self.amx_bf16).then_some(())?;
        self.mhz.map(|mhz| 1024.0 * mhz * 1e6)
    }

    /// Peak fp32 FLOP/s of one core's FMA units at the listed clock, with the unit's name:
    /// AVX-512 64 FLOP per cycle (two 512-bit FMA units), or 32 on AMD's Zen 4 (family 0x19),
    /// which runs AVX-512 over its two 256-bit FMA units; AVX2 32 (two 256-bit units), or 16 on
    /// AMD's first Zen cores (family 0x17, model < 0x30), which split a 256-bit FMA over two
    /// 128-bit halves. The listed clock is the base clock on most virtual machines, so a core
    /// running at its boost clock can reach more than 100 % of this.
    pub fn fma_peak_flops_per_core(&self) -> Option<(f64, &'static str)> {
        let amd_family = |f: u32| self.vendor == "AuthenticAMD" && self.family_model.is_some_and(|(fam, _)| fam == f);
        let (per_cycle, unit) = if self.avx512f && amd_family(0x19) {
            (32.0, "AVX-512 FMA on 256-bit units")
        } else if self.avx512f {
            (64.0, "AVX-512 FMA")
        } else if self.avx2_fma {
            let first_zen =
                self.vendor == "AuthenticAMD" && self.family_model.is_some_and(|(f, m)| f == 0x17 && m < 0x30);
            (if first_zen { 16.0 } else { 32.0 }, "AVX2 FMA")
        } else {
            return None;
        };
        self.mhz.map(|mhz| (per_cycle * mhz * 1e6, unit))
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
    const EPYC: &str = "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\nmodel\t\t: 1\n\
model name\t: AMD EPYC 7B13\ncpu MHz\t\t: 2445.406\nflags\t\t: fpu sse avx avx2 fma\n";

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
        assert_eq!(e.describe(), "AMD EPYC 7B13 (family 25 model 1, AVX2, 1 logical CPUs)");
        assert_eq!(x.describe(), "Intel(R) Xeon(R) Processor (AMX-BF16, 2 logical CPUs)", "no family listed");
        assert_eq!((e.vendor.as_str(), e.family_model), ("AuthenticAMD", Some((25, 1))));
    }

    #[test]
    fn the_fma_peak_follows_the_widest_unit_and_the_first_zen_cores_half_width() {
        let peak = |text: &str| CpuInfo::parse(text).fma_peak_flops_per_core();
        let (x, unit) = peak(XEON).unwrap_or_default();
        assert_eq!(unit, "AVX-512 FMA");
        assert!((x - 64.0 * 2100e6).abs() < 1.0);
        let (e, unit) = peak(EPYC).unwrap_or_default();
        assert_eq!(unit, "AVX2 FMA");
        assert!((e - 32.0 * 2445.406e6).abs() < 1.0);
        let naples = EPYC.replace("cpu family\t: 25", "cpu family\t: 23");
        assert!((peak(&naples).unwrap_or_default().0 - 16.0 * 2445.406e6).abs() < 1.0, "Zen 1: 128-bit halves");
        let rome = naples.replace("model\t\t: 1\n", "model\t\t: 49\n");
        assert!((peak(&rome).unwrap_or_default().0 - 32.0 * 2445.406e6).abs() < 1.0, "Zen 2: full width");
        let intel = naples.replace("AuthenticAMD", "GenuineIntel");
        assert!((peak(&intel).unwrap_or_default().0 - 32.0 * 2445.406e6).abs() < 1.0, "only AMD's family 0x17");
        let zen4 = EPYC.replace("model\t\t: 1\n", "model\t\t: 17\n").replace("fma\n", "fma avx512f avx512_bf16\n");
        assert_eq!(peak(&zen4).map(|p| p.1), Some("AVX-512 FMA on 256-bit units"));
        assert!((peak(&zen4).unwrap_or_default().0 - 32.0 * 2445.406e6).abs() < 1.0, "Zen 4: AVX-512 on 256-bit FMAs");
        let zen5 = zen4.replace("cpu family\t: 25", "cpu family\t: 26");
        assert!((peak(&zen5).unwrap_or_default().0 - 64.0 * 2445.406e6).abs() < 1.0, "Zen 5: 512-bit FMAs");
        assert_eq!(peak("model name: X\nflags: avx2 fma\n"), None, "no clock, no peak");
        assert_eq!(peak("model name: X\ncpu MHz: 2000\nflags: avx\n"), None, "no FMA, no peak");
    }

    #[test]
    fn a_flag_must_match_a_whole_word_and_unknown_input_has_no_features() {
        let c = CpuInfo::parse("model name: X\nflags: amx_bf16x avx2\n");
        assert!(!c.amx_bf16 && !c.avx2_fma);
        let u = CpuInfo::parse("");
        assert_eq!((u.model.as_str(), u.best_unit()), ("unknown CPU", "baseline"));
    }
}
