//! Fault injection for tests: `VKDEFORM_INJECT` (or `ContextOptions::inject`) makes chosen
//! allocations fail with out-of-device-memory and chosen submissions lose the device, so that
//! the error paths run on any machine.
//!
//! The value is a comma-separated list of `oom:TEXT` (every allocation whose debug name
//! contains TEXT fails as `VK_ERROR_OUT_OF_DEVICE_MEMORY` would) and `device-lost:TEXT` (the
//! first submission whose label contains TEXT reports `VK_ERROR_DEVICE_LOST`; from then on the
//! device counts as lost, as after a real loss).

use crate::error::{Error, Result};

#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct FaultPlan {
    pub oom: Vec<String>,
    pub device_lost: Vec<String>,
}

impl FaultPlan {
    pub fn parse(spec: &str) -> Result<Self> {
        let mut plan = FaultPlan::default();
        for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            match part.split_once(':') {
                Some(("oom", t)) if !t.is_empty() => plan.oom.push(t.to_string()),
                Some(("device-lost", t)) if !t.is_empty() => plan.device_lost.push(t.to_string()),
                _ => {
                    return Err(Error::input(
                        "VKDEFORM_INJECT",
                        format!("`{part}` is not oom:TEXT or device-lost:TEXT (TEXT: part of a debug name or label)"),
                    ))
                }
            }
        }
        Ok(plan)
    }

    /// The plan from `VKDEFORM_INJECT` (empty when unset).
    pub fn from_env() -> Result<Self> {
        match std::env::var("VKDEFORM_INJECT") {
            Ok(v) => Self::parse(&v),
            Err(_) => Ok(Self::default()),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.oom.is_empty() && self.device_lost.is_empty()
    }

    pub(crate) fn fails_allocation(&self, name: &str) -> bool {
        self.oom.iter().any(|t| name.contains(t.as_str()))
    }

    pub(crate) fn loses_device(&self, label: &str) -> bool {
        self.device_lost.iter().any(|t| label.contains(t.as_str()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_parse_and_bad_ones_name_the_variable() {
        let p = FaultPlan::parse("oom:forward A, device-lost:chainmail").unwrap();
        assert_eq!(p.oom, vec!["forward A"]);
        assert!(p.fails_allocation("forward A") && !p.fails_allocation("inverse"));
        assert!(p.loses_device("stage 2: chainmail batch 1") && !p.loses_device("render"));
        assert!(FaultPlan::parse("").unwrap().is_empty());
        for bad in ["oom", "oom:", "lost:x", "device-lost"] {
            let e = FaultPlan::parse(bad).unwrap_err().to_string();
            assert!(e.starts_with("VKDEFORM_INJECT") && e.contains(bad), "{e}");
        }
    }
}
