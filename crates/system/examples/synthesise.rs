//! Turns a WAV file into head motion with a trained system, as CSV on standard output:
//! `cargo run --release -p hms-system --example synthesise -- MODEL_DIR SPEECH.wav [SPEAKER]`
//! (`MODEL_DIR` is a bundle that `cargo xtask experiment` wrote under `OUT/models/`).

#![allow(clippy::print_stdout)]

use hms_blas as _;
use hms_system::SystemBundle;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(model), Some(wav)) = (args.get(1), args.get(2)) else {
        return Err("usage: synthesise MODEL_DIR SPEECH.wav [SPEAKER]".into());
    };
    let bundle = SystemBundle::load(model.as_ref())?;
    let speaker = args.get(3).map_or(bundle.speakers()[0], String::as_str);
    let audio = hms_speech::read_wav(wav.as_ref(), 0)?;
    let motion = bundle.synthesise(&audio.samples, audio.rate, speaker)?;
    let mut out = String::from("time_s,pitch_deg,yaw_deg,roll_deg\n");
    for (t, r) in motion.data().rows().into_iter().enumerate() {
        out += &format!(
            "{:.2},{:.4},{:.4},{:.4}\n",
            t as f64 / 100.0,
            r[0],
            r[1],
            r[2]
        );
    }
    print!("{out}");
    Ok(())
}
