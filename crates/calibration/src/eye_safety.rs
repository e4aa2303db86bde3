//! The IR LEDs against the eye-safety limits of IEC 62471 (photobiological safety of lamps),
//! as the founding thesis applies them (§4-1-1): the infrared limit for the cornea and lens
//! (780–3000 nm) and the retinal thermal limit for a weak visual stimulus (780–1400 nm).
//!
//! Both limits are the standard's for long exposures, which a treatment session is: the
//! cornea's `E_IR ≤ 100 W/m²` (t > 1000 s) and the retina's `L_IR ≤ 6000 / α_eff W/(m²·sr)`
//! (t > 10 s). A strobed LED is judged by its time average (its peak intensity times the
//! strobe's duty cycle); the peak is reported beside it.
//!
//! - Cornea: every LED shines on the one cornea, so their irradiances add:
//!   `E = Σ duty_i · I_i / d_i²` (`I` radiant intensity in W/sr, `d` the LED's distance to the
//!   eye in m). The thesis's example: `2 × 0.55 W/sr / (0.2 m)² = 27.5 W/m²`.
//! - Retina: each LED images on its own retinal spot, so each is judged alone. The source
//!   subtends `α = Z / d` with `Z = (l + w) / 2` its mean extent; the standard takes
//!   `α_eff = α` clamped to [0.011, 0.1] rad, and for a source smaller than 0.011 rad it
//!   averages the radiance over that field of view: `L_IR = R(λ) · duty · E / Ω`,
//!   `Ω = π α_eff² / 4`, with `E = I / d²` and the burn hazard weighting `R(λ)`.
//!   (The thesis's equation 4-3 puts the die's own radiance, `R · I / Z²` = 2444 mW/mm²/sr,
//!   against the limit; [`die_radiance_mw_mm2_sr`] reproduces it, but that radiance is the
//!   source's, not what the standard averages over its field of view, and the units of its
//!   comparison do not match: this module uses the standard's.)

use serde::{Deserialize, Serialize};

/// The cornea and lens limit for infrared radiation (780–3000 nm), exposures over 1000 s.
pub const CORNEA_LIMIT_W_M2: f64 = 100.0;

/// The retinal thermal limit for a weak visual stimulus (780–1400 nm), exposures over
/// 10 s: this constant divided by `α_eff` in rad, in W/(m²·sr).
pub const RETINA_LIMIT_W_M2_SR_RAD: f64 = 6000.0;

/// The smallest and largest angular subtense the retinal limit takes (rad).
pub const ALPHA_MIN_RAD: f64 = 0.011;
pub const ALPHA_MAX_RAD: f64 = 0.1;

/// The wavelengths the two limits are defined for (nm).
pub const CORNEA_BAND_NM: (f64, f64) = (780.0, 3000.0);
pub const RETINA_BAND_NM: (f64, f64) = (780.0, 1400.0);

/// What an LED emits, from its data sheet and its drive: the calibration's LED section.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Emission {
    /// Radiant intensity on axis at the drive current used (mW/sr).
    pub radiant_intensity_mw_sr: f64,
    pub peak_wavelength_nm: f64,
    /// The emitting area's length and width (mm).
    pub source_mm: [f64; 2],
    /// The fraction of the time it is lit (the strobe's exposure over its period; 1: DC).
    pub duty_cycle: f64,
}

impl Emission {
    /// Why these figures cannot be judged, if they cannot.
    pub fn check(&self) -> Result<(), String> {
        let finite = [
            self.radiant_intensity_mw_sr,
            self.peak_wavelength_nm,
            self.source_mm[0],
            self.source_mm[1],
            self.duty_cycle,
        ]
        .iter()
        .all(|v| v.is_finite());
        if !finite {
            return Err("every figure must be a finite number".into());
        }
        if self.radiant_intensity_mw_sr < 0.0 {
            return Err(format!(
                "radiant_intensity_mw_sr = {} must not be negative",
                self.radiant_intensity_mw_sr
            ));
        }
        if !(self.source_mm[0] > 0.0 && self.source_mm[1] > 0.0) {
            return Err(format!(
                "source_mm = {:?}: both sides must be above 0",
                self.source_mm
            ));
        }
        if !(self.duty_cycle > 0.0 && self.duty_cycle <= 1.0) {
            return Err(format!(
                "duty_cycle = {} must be in (0, 1]",
                self.duty_cycle
            ));
        }
        let (low, high) = CORNEA_BAND_NM;
        if !(low..=high).contains(&self.peak_wavelength_nm) {
            return Err(format!(
                "peak_wavelength_nm = {}: the limits checked here hold for {low}-{high} nm \
                 (infrared); a visible or UV source needs the standard's other limits",
                self.peak_wavelength_nm
            ));
        }
        Ok(())
    }

    /// The mean extent `Z = (l + w) / 2` (mm).
    pub fn extent_mm(&self) -> f64 {
        (self.source_mm[0] + self.source_mm[1]) / 2.0
    }
}

/// The retinal thermal hazard weighting `R(λ)` of IEC 62471 in the near infrared:
/// `10^((700 − λ) / 500)` for 700–1050 nm, 0.2 for 1050–1400 nm, 0 beyond.
pub fn burn_weight(wavelength_nm: f64) -> f64 {
    if (700.0..=1050.0).contains(&wavelength_nm) {
        10f64.powf((700.0 - wavelength_nm) / 500.0)
    } else if (1050.0..=1400.0).contains(&wavelength_nm) {
        0.2
    } else {
        0.0
    }
}

/// The die's own weighted radiance as the thesis's equation 4-3 writes it: `R · I / Z²`
/// (mW/mm²/sr, with `I` in mW/sr and `Z` in mm).
pub fn die_radiance_mw_mm2_sr(intensity_mw_sr: f64, weight: f64, extent_mm: f64) -> f64 {
    intensity_mw_sr * weight / (extent_mm * extent_mm)
}

/// One LED's part of the check.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LedExposure {
    pub name: String,
    pub distance_mm: f64,
    /// Its peak and time-averaged irradiance at the eye (W/m²).
    pub peak_irradiance_w_m2: f64,
    pub irradiance_w_m2: f64,
    pub alpha_rad: f64,
    pub alpha_eff_rad: f64,
    pub burn_weight: f64,
    /// Its time-averaged weighted radiance on the standard's field of view, and the limit.
    pub retina_w_m2_sr: f64,
    pub retina_limit_w_m2_sr: f64,
}

impl LedExposure {
    pub fn retina_margin(&self) -> f64 {
        self.retina_limit_w_m2_sr / self.retina_w_m2_sr
    }

    pub fn retina_ok(&self) -> bool {
        self.retina_w_m2_sr <= self.retina_limit_w_m2_sr
    }
}

/// The whole check at one eye position.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Assessment {
    pub leds: Vec<LedExposure>,
    /// Every LED's time-averaged irradiance on the cornea, summed (W/m²), and its peak.
    pub cornea_w_m2: f64,
    pub cornea_peak_w_m2: f64,
    pub cornea_limit_w_m2: f64,
}

impl Assessment {
    pub fn cornea_margin(&self) -> f64 {
        self.cornea_limit_w_m2 / self.cornea_w_m2
    }

    pub fn cornea_ok(&self) -> bool {
        self.cornea_w_m2 <= self.cornea_limit_w_m2
    }

    /// Every limit kept.
    pub fn safe(&self) -> bool {
        self.cornea_ok() && self.leds.iter().all(LedExposure::retina_ok)
    }

    /// The check as the operator reads it: one line per LED (its time-averaged irradiance
    /// E and weighted retinal radiance L_IR), the cornea's sum, each with its margin (limit
    /// over value).
    pub fn table(&self) -> String {
        let mut out = String::new();
        out.push_str(&format!(
            "{:<8} {:>9} {:>20} {:>11} {:>7} {:>13} {:>11} {:>8}\n",
            "LED",
            "distance",
            "E W/m2 (peak)",
            "alpha_eff",
            "R(λ)",
            "L_IR W/m2/sr",
            "limit",
            "margin"
        ));
        for led in &self.leds {
            out.push_str(&format!(
                "{:<8} {:>6.1} mm {:>9.2} ({:>8.2}) {:>7.4} rad {:>7.3} {:>13.4e} {:>11.4e} {:>7.1}x {}\n",
                led.name,
                led.distance_mm,
                led.irradiance_w_m2,
                led.peak_irradiance_w_m2,
                led.alpha_eff_rad,
                led.burn_weight,
                led.retina_w_m2_sr,
                led.retina_limit_w_m2_sr,
                led.retina_margin(),
                if led.retina_ok() { "ok" } else { "ABOVE THE LIMIT" },
            ));
        }
        out.push_str(&format!(
            "cornea/lens: {:.2} W/m2 (peak {:.2}) against {:.0} W/m2: margin {:.1}x {}\n",
            self.cornea_w_m2,
            self.cornea_peak_w_m2,
            self.cornea_limit_w_m2,
            self.cornea_margin(),
            if self.cornea_ok() {
                "ok"
            } else {
                "ABOVE THE LIMIT"
            },
        ));
        out
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SafetyError {
    #[error(
        "LED {0}: no emission figures in the calibration (its radiant intensity, peak \
         wavelength, source size and duty cycle: `eyegate calibrate led-emission`)"
    )]
    NoEmission(String),
    #[error("LED {led}: {message}")]
    Invalid { led: String, message: String },
    #[error("LED {0} is at the eye's position: no distance to judge")]
    AtTheEye(String),
    #[error("the calibration has no LEDs")]
    NoLeds,
}

/// Judges every LED of `leds` (name, position in the world in mm, emission) for an eye
/// whose cornea is at `eye_mm` (world, mm).
pub fn assess(
    leds: &[(String, [f64; 3], Option<Emission>)],
    eye_mm: [f64; 3],
) -> Result<Assessment, SafetyError> {
    if leds.is_empty() {
        return Err(SafetyError::NoLeds);
    }
    let mut out = Vec::with_capacity(leds.len());
    for (name, position_mm, emission) in leds {
        let emission = emission.ok_or_else(|| SafetyError::NoEmission(name.clone()))?;
        emission.check().map_err(|message| SafetyError::Invalid {
            led: name.clone(),
            message,
        })?;
        let distance_mm = (0..3)
            .map(|i| (position_mm[i] - eye_mm[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        if !(distance_mm > 0.0) {
            return Err(SafetyError::AtTheEye(name.clone()));
        }
        out.push(exposure(name, &emission, distance_mm));
    }
    let cornea_w_m2 = out.iter().map(|l| l.irradiance_w_m2).sum();
    let cornea_peak_w_m2 = out.iter().map(|l| l.peak_irradiance_w_m2).sum();
    Ok(Assessment {
        leds: out,
        cornea_w_m2,
        cornea_peak_w_m2,
        cornea_limit_w_m2: CORNEA_LIMIT_W_M2,
    })
}

/// One LED at `distance_mm` from the eye.
pub fn exposure(name: &str, emission: &Emission, distance_mm: f64) -> LedExposure {
    let d_m = distance_mm / 1000.0;
    let intensity_w_sr = emission.radiant_intensity_mw_sr / 1000.0;
    let peak_irradiance_w_m2 = intensity_w_sr / (d_m * d_m);
    let irradiance_w_m2 = peak_irradiance_w_m2 * emission.duty_cycle;
    let alpha_rad = emission.extent_mm() / distance_mm;
    let alpha_eff_rad = alpha_rad.clamp(ALPHA_MIN_RAD, ALPHA_MAX_RAD);
    let weight = if (RETINA_BAND_NM.0..=RETINA_BAND_NM.1).contains(&emission.peak_wavelength_nm) {
        burn_weight(emission.peak_wavelength_nm)
    } else {
        0.0
    };
    // The source's own radiance where it fills the field, its irradiance spread over the
    // field of view where it is smaller: both are E / Ω with Ω the larger solid angle.
    let solid_angle_sr = std::f64::consts::PI * alpha_eff_rad * alpha_eff_rad / 4.0;
    let retina_w_m2_sr = weight * irradiance_w_m2 / solid_angle_sr;
    LedExposure {
        name: name.to_owned(),
        distance_mm,
        peak_irradiance_w_m2,
        irradiance_w_m2,
        alpha_rad,
        alpha_eff_rad,
        burn_weight: weight,
        retina_w_m2_sr,
        retina_limit_w_m2_sr: RETINA_LIMIT_W_M2_SR_RAD / alpha_eff_rad,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The thesis's LED: SFH4554 at 1 A DC, 550 mW/sr, 860 nm, a 0.3 x 0.3 mm die.
    fn sfh4554() -> Emission {
        Emission {
            radiant_intensity_mw_sr: 550.0,
            peak_wavelength_nm: 860.0,
            source_mm: [0.3, 0.3],
            duty_cycle: 1.0,
        }
    }

    fn close(a: f64, b: f64, tolerance: f64) -> bool {
        (a - b).abs() <= tolerance
    }

    #[test]
    fn the_thesis_cornea_figure_is_27_5_w_per_m2() {
        // Two LEDs, each 200 mm from the eye (equation 4-1).
        let leds = [
            ("led1".to_owned(), [0.0, 0.0, 0.0], Some(sfh4554())),
            ("led2".to_owned(), [0.0, 0.0, 400.0], Some(sfh4554())),
        ];
        let a = assess(&leds, [0.0, 0.0, 200.0]).unwrap();
        assert!(close(a.cornea_w_m2, 27.5, 1e-9), "{}", a.cornea_w_m2);
        assert!(close(a.cornea_margin(), 100.0 / 27.5, 1e-9));
        assert!(a.cornea_ok());
        // Equation 4-2: alpha = 0.3 mm / 200 mm.
        assert!(close(a.leds[0].alpha_rad, 0.0015, 1e-12));
        assert_eq!(a.leds[0].alpha_eff_rad, ALPHA_MIN_RAD);
        assert!(a.safe(), "{}", a.table());
    }

    #[test]
    fn the_thesis_die_radiance_is_2444_mw_per_mm2_sr() {
        // Equation 4-3, with the thesis's R(860 nm) = 0.40.
        let l = die_radiance_mw_mm2_sr(550.0, 0.40, sfh4554().extent_mm());
        assert!(close(l, 2444.44, 0.01), "{l}");
    }

    #[test]
    fn the_retina_is_judged_on_the_standards_field_of_view() {
        let led = exposure("led1", &sfh4554(), 200.0);
        // R(860) = 10^(-160/500).
        assert!(close(led.burn_weight, 0.4786, 1e-4), "{}", led.burn_weight);
        // 13.75 W/m² over pi/4 · 0.011² sr, weighted.
        let expected = 0.4786 * 13.75 / (std::f64::consts::PI / 4.0 * 0.011 * 0.011);
        assert!(
            close(led.retina_w_m2_sr, expected, expected * 1e-4),
            "{}",
            led.retina_w_m2_sr
        );
        assert!(close(led.retina_limit_w_m2_sr, 6000.0 / 0.011, 1e-6));
        assert!(led.retina_ok());
        // A large source fills the field: its own radiance, against its own alpha's limit.
        let panel = Emission {
            source_mm: [8.0, 8.0],
            ..sfh4554()
        };
        let big = exposure("panel", &panel, 200.0);
        assert!(close(big.alpha_eff_rad, 0.04, 1e-12));
        assert!(close(big.retina_limit_w_m2_sr, 6000.0 / 0.04, 1e-6));
    }

    #[test]
    fn the_strobe_divides_the_average_and_the_limits_refuse_a_bright_led() {
        let strobed = Emission {
            duty_cycle: 0.25,
            ..sfh4554()
        };
        let led = exposure("led1", &strobed, 200.0);
        assert!(close(led.irradiance_w_m2, 13.75 / 4.0, 1e-9));
        assert!(close(led.peak_irradiance_w_m2, 13.75, 1e-9));
        // Ten times the intensity at 100 mm: 4 x 10 x 13.75 x 2 = 1100 W/m² on the cornea.
        let bright = Emission {
            radiant_intensity_mw_sr: 5500.0,
            ..sfh4554()
        };
        let leds = [
            ("led1".to_owned(), [0.0, 0.0, 0.0], Some(bright)),
            ("led2".to_owned(), [0.0, 0.0, 200.0], Some(bright)),
        ];
        let a = assess(&leds, [0.0, 0.0, 100.0]).unwrap();
        assert!(!a.cornea_ok() && !a.safe());
        assert!(close(a.cornea_w_m2, 1100.0, 1e-6));
        assert!(a.table().contains("ABOVE THE LIMIT"), "{}", a.table());
    }

    #[test]
    fn missing_or_impossible_figures_are_errors() {
        let leds = [("led1".to_owned(), [0.0; 3], None)];
        assert_eq!(
            assess(&leds, [0.0, 0.0, 200.0]),
            Err(SafetyError::NoEmission("led1".into()))
        );
        for bad in [
            Emission {
                duty_cycle: 0.0,
                ..sfh4554()
            },
            Emission {
                peak_wavelength_nm: 550.0,
                ..sfh4554()
            },
            Emission {
                source_mm: [0.0, 0.3],
                ..sfh4554()
            },
            Emission {
                radiant_intensity_mw_sr: f64::NAN,
                ..sfh4554()
            },
        ] {
            let leds = [("led1".to_owned(), [0.0; 3], Some(bad))];
            assert!(matches!(
                assess(&leds, [0.0, 0.0, 200.0]),
                Err(SafetyError::Invalid { .. })
            ));
        }
        let leds = [("led1".to_owned(), [0.0; 3], Some(sfh4554()))];
        assert_eq!(
            assess(&leds, [0.0; 3]),
            Err(SafetyError::AtTheEye("led1".into()))
        );
        assert_eq!(assess(&[], [0.0; 3]), Err(SafetyError::NoLeds));
    }
}
