//! `eyegate calibrate led-emission` and `eyegate calibrate eye-safety`: what the LEDs emit,
//! kept in the calibration, and the check against IEC 62471's limits for the cornea and the
//! retina at the patient's eye (docs/eye-safety.md).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Args;

use calibration::Calibration;
use calibration::eye_safety::{Assessment, Emission};
use messages::{Gaze, TopicKind};
use recording::{Entry, Recording};

use super::{earlier_notes, write_calibration};

#[derive(Args, Debug)]
pub struct LedEmissionArgs {
    /// The calibration file whose LEDs get the figures (updated in place, or --out).
    #[arg(long)]
    pub calibration: PathBuf,
    /// Which LEDs (by name; repeat): default every LED of the file.
    #[arg(long = "led", value_name = "NAME")]
    pub leds: Vec<String>,
    /// Radiant intensity on axis at the drive current used, from the data sheet (mW/sr).
    #[arg(long, value_name = "MW_PER_SR")]
    pub intensity_mw_sr: f64,
    /// Peak wavelength (nm).
    #[arg(long, value_name = "NM")]
    pub wavelength_nm: f64,
    /// The emitting area, LENGTHxWIDTH in mm (the die, or the lens's apparent source).
    #[arg(long, value_name = "LxW", value_parser = parse_size)]
    pub source_mm: [f64; 2],
    /// The fraction of the time the LED is lit: the strobe's exposure over its period
    /// (1 for DC).
    #[arg(long, value_name = "FRACTION")]
    pub duty_cycle: f64,
    /// The calibration file to write (default: update --calibration in place).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn parse_size(text: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = text.split(['x', 'X']).collect();
    match parts.as_slice() {
        [l, w] => match (l.trim().parse::<f64>(), w.trim().parse::<f64>()) {
            (Ok(l), Ok(w)) => Ok([l, w]),
            _ => Err(format!(
                "{text:?}: expected LENGTHxWIDTH in mm, e.g. 0.3x0.3"
            )),
        },
        _ => Err(format!(
            "{text:?}: expected LENGTHxWIDTH in mm, e.g. 0.3x0.3"
        )),
    }
}

pub fn run_emission(args: &LedEmissionArgs) -> anyhow::Result<()> {
    let mut calibration = Calibration::load(&args.calibration)?;
    let emission = Emission {
        radiant_intensity_mw_sr: args.intensity_mw_sr,
        peak_wavelength_nm: args.wavelength_nm,
        source_mm: args.source_mm,
        duty_cycle: args.duty_cycle,
    };
    if let Err(message) = emission.check() {
        bail!("{message}");
    }
    for name in &args.leds {
        if !calibration.leds.iter().any(|l| &l.name == name) {
            let known: Vec<&str> = calibration.leds.iter().map(|l| l.name.as_str()).collect();
            bail!(
                "--led {name}: {} has no such LED (it has {})",
                args.calibration.display(),
                known.join(", ")
            );
        }
    }
    let mut set = Vec::new();
    for led in &mut calibration.leds {
        if args.leds.is_empty() || args.leds.contains(&led.name) {
            led.emission = Some(emission);
            set.push(led.name.clone());
        }
    }
    let line = format!(
        "LED emission ({}): {} mW/sr at {} nm, source {}x{} mm, duty cycle {}",
        set.join(", "),
        emission.radiant_intensity_mw_sr,
        emission.peak_wavelength_nm,
        emission.source_mm[0],
        emission.source_mm[1],
        emission.duty_cycle
    );
    println!("{line}");
    let out = args.out.as_ref().unwrap_or(&args.calibration);
    let mut header = earlier_notes(&args.calibration, &["# LED emission"]);
    header.push_str(&format!("# {line}\n"));
    write_calibration(out, &header, &calibration)
}

#[derive(Args, Debug)]
pub struct EyeSafetyArgs {
    /// The calibration file with the LEDs' positions and emission.
    #[arg(long)]
    pub calibration: PathBuf,
    /// The cornea's position, X,Y,Z in mm (world = the left camera's frame).
    #[arg(long, value_name = "X,Y,Z", value_parser = super::parse_xyz, conflicts_with_all = ["distance_mm", "recording"])]
    pub eye_mm: Option<[f64; 3]>,
    /// Every LED at this distance from the eye (mm), as the thesis's worked example.
    #[arg(long, value_name = "MM", conflicts_with = "recording")]
    pub distance_mm: Option<f64>,
    /// The eye where the solver saw it: the median cornea centre of a recording's gaze
    /// samples.
    #[arg(long, value_name = "FILE")]
    pub recording: Option<PathBuf>,
    /// Print the figures as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The median cornea centre of a recording's gaze samples (world, mm).
fn recorded_eye(path: &std::path::Path) -> anyhow::Result<[f64; 3]> {
    let recording = Recording::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut centres: [Vec<f64>; 3] = Default::default();
    recording.entries_ahead(|entries| {
        for entry in entries.by_ref() {
            let Ok(Entry::Message { channel, data, .. }) = entry else {
                continue;
            };
            if !matches!(channel.kind, Some(TopicKind::Gaze)) {
                continue;
            }
            if let Ok(gaze) = serde_json::from_slice::<Gaze>(&data)
                && let Ok(pose) = gaze.pose
            {
                for (axis, c) in centres.iter_mut().zip(pose.cornea_centre_mm) {
                    axis.push(c);
                }
            }
        }
    });
    if centres[0].is_empty() {
        bail!(
            "{}: no gaze sample with an eye pose: give the eye's position (--eye-mm or \
             --distance-mm)",
            path.display()
        );
    }
    Ok(centres.map(|mut axis| {
        let middle = axis.len() / 2;
        *axis.select_nth_unstable_by(middle, f64::total_cmp).1
    }))
}

fn print(assessment: &Assessment, json: bool) -> anyhow::Result<()> {
    if json {
        let value = serde_json::json!({
            "safe": assessment.safe(),
            "cornea_margin": assessment.cornea_margin(),
            "retina_margins": assessment.leds.iter().map(|l| l.retina_margin()).collect::<Vec<_>>(),
            "assessment": assessment,
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        print!("{}", assessment.table());
    }
    Ok(())
}

pub fn run_check(args: &EyeSafetyArgs) -> anyhow::Result<ExitCode> {
    let calibration = Calibration::load(&args.calibration)?;
    let assessment = match (&args.eye_mm, args.distance_mm, &args.recording) {
        (Some(eye), _, _) => calibration.eye_safety(*eye)?,
        (None, Some(d), _) => {
            if !(d.is_finite() && d > 0.0) {
                bail!("--distance-mm {d}: must be above 0");
            }
            // Each LED straight in front of the eye at d: the eye at the origin, each LED
            // on its own axis (only the distances count).
            let mut at_distance = calibration.clone();
            for led in &mut at_distance.leds {
                led.position_mm = [0.0, 0.0, d];
            }
            at_distance.eye_safety([0.0; 3])?
        }
        (None, None, Some(file)) => {
            let eye = recorded_eye(file)?;
            if !args.json {
                println!(
                    "the eye (median cornea centre of {}): ({:.1}, {:.1}, {:.1}) mm",
                    file.display(),
                    eye[0],
                    eye[1],
                    eye[2]
                );
            }
            calibration.eye_safety(eye)?
        }
        (None, None, None) => {
            bail!("where is the eye? give --eye-mm X,Y,Z, --distance-mm D or --recording FILE")
        }
    };
    print(&assessment, args.json)?;
    if assessment.safe() {
        if !args.json {
            println!(
                "SAFE: every limit kept (IEC 62471, exposures over 1000 s at the cornea, over 10 s at the retina)"
            );
        }
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!(
            "REFUSED: above an eye-safety limit; lower the LEDs' drive current or duty cycle, \
             or move them away from the eye, and run `eyegate calibrate led-emission` again"
        );
        Ok(ExitCode::FAILURE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_and_points_parse_and_bad_ones_are_named() {
        assert_eq!(parse_size("0.3x0.3"), Ok([0.3, 0.3]));
        assert_eq!(parse_size("1X2"), Ok([1.0, 2.0]));
        assert!(parse_size("0.3").unwrap_err().contains("LENGTHxWIDTH"));
        assert_eq!(super::super::parse_xyz("1,2,3"), Ok([1.0, 2.0, 3.0]));
        assert!(super::super::parse_xyz("1,2").is_err());
        assert!(super::super::parse_xyz("1,2,inf").is_err());
    }
}
