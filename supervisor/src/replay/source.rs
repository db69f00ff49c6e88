//! Reading a recording: the topics replay needs from `run.mcap`, through
//! the recording's own format (`crate::record::format`), and the recorded
//! run's configuration, `config.toml` beside it.

use std::path::Path;

use hand_stack::config::StackConfig;

use super::inputs::Recording;
use crate::record::format::{CONTROLLER_COMMAND, PLANT_STATE, VISION_ESTIMATE};

/// A recording as replay takes it.
pub struct Recorded {
    /// States, estimates, commands.
    pub topics: Recording,
    /// The configuration the run ran.
    pub config: StackConfig,
}

/// Why a recording cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct SourceError(String);

/// Reads `path` (a run's `run.mcap`) and the `config.toml` beside it. The
/// commands come in the order of their publication (the log time; the
/// file's order where it is the same).
pub fn read(path: &Path) -> Result<Recorded, SourceError> {
    let bad = |what: String| SourceError(format!("{}: {what}", path.display()));
    let file = std::fs::File::open(path).map_err(|e| bad(format!("cannot be read ({e})")))?;
    let meta = file
        .metadata()
        .map_err(|e| bad(format!("cannot be read ({e})")))?;
    if meta.is_dir() {
        return Err(bad(
            "is a directory; give the recording in it, DIR/run.mcap".into(),
        ));
    }
    if !meta.is_file() {
        return Err(bad("is not a file; give a run's run.mcap".into()));
    }
    // Mapped, not read into memory: a recording with the camera's frames
    // holds about 400 KB per frame, gigabytes for a long run, and replay
    // needs only the small topics; the kernel pages the file in as the
    // stream passes and can drop what it has passed.
    // SAFETY: the map is only read, and lives only in this function. A
    // recording is complete (mcap's footer) only once its run has ended, so
    // nothing writes to it while it is replayed; were it cut meanwhile, the
    // read of a vanished page would end the process (SIGBUS), never give
    // wrong data.
    let bytes = unsafe { memmap2::Mmap::map(&file) }
        .map_err(|e| bad(format!("cannot be mapped into memory ({e})")))?;
    let stream = mcap::MessageStream::new(&bytes)
        .map_err(|e| bad(format!("is not an MCAP recording ({e})")))?;
    let mut topics = Recording::default();
    let mut commands = Vec::new();
    for message in stream {
        let m = message.map_err(|e| bad(format!("is corrupt or not an MCAP recording ({e})")))?;
        let broken = |e: crate::record::format::DecodeError| {
            bad(format!(
                "message on {} at {} ns: {e}",
                m.channel.topic, m.log_time
            ))
        };
        if let Some(s) = PLANT_STATE.decode(&m) {
            topics.states.push(s.map_err(broken)?.sample);
        } else if let Some(e) = VISION_ESTIMATE.decode(&m) {
            topics.estimates.push(e.map_err(broken)?.sample);
        } else if let Some(c) = CONTROLLER_COMMAND.decode(&m) {
            let c = c.map_err(broken)?;
            commands.push((c.publish_time_ns, c.sample));
        }
    }
    commands.sort_by_key(|(t, _)| *t);
    topics.commands = commands.into_iter().map(|(_, c)| c).collect();
    let config_path = path.with_file_name("config.toml");
    let config = StackConfig::load(Some(&config_path)).map_err(|e| {
        SourceError(format!(
            "the recorded run's configuration, {} beside the recording, cannot be used: {e}",
            config_path.display()
        ))
    })?;
    Ok(Recorded { topics, config })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::format::{encode, Recordable};
    use hand_bus::{PlantState, TorqueCommand};
    use std::collections::BTreeMap;

    fn write<T: Recordable>(w: &mut mcap::Writer<std::fs::File>, channel: u16, samples: &[T]) {
        for s in samples {
            let t = s.publish_time_ns().unwrap_or(0);
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: 0,
                log_time: t,
                publish_time: t,
            };
            w.write_to_known_channel(&header, &encode(t, s.sequence(), s))
                .unwrap();
        }
    }

    /// A recording whose command channel holds `commands` in that file
    /// order, beside a default config.toml.
    fn recording(dir: &Path, commands: &[TorqueCommand]) -> std::path::PathBuf {
        let path = dir.join("run.mcap");
        let mut w = mcap::Writer::new(std::fs::File::create(&path).unwrap()).unwrap();
        let none = BTreeMap::new();
        let states = w.add_channel(0, PLANT_STATE.topic, "json", &none).unwrap();
        let cmds = w
            .add_channel(0, CONTROLLER_COMMAND.topic, "json", &none)
            .unwrap();
        let state = |seq| PlantState {
            seq,
            t_sample_ns: seq * 1000,
            ..Default::default()
        };
        write(&mut w, states, &[state(0), state(1)]);
        write(&mut w, cmds, commands);
        w.finish().unwrap();
        let cfg = StackConfig::default().to_toml_string();
        std::fs::write(dir.join("config.toml"), cfg).unwrap();
        path
    }

    fn command(seq: u64, t: u64) -> TorqueCommand {
        TorqueCommand {
            seq,
            t_computed_ns: t,
            estimate_theta_o: f64::NAN,
            ..Default::default()
        }
    }

    #[test]
    fn commands_come_in_publication_order_with_their_nan_bits() {
        let dir = tempfile::tempdir().unwrap();
        let path = recording(dir.path(), &[command(1, 2000), command(0, 1000)]);
        let r = read(&path).unwrap();
        assert_eq!(r.topics.states.len(), 2);
        let seqs: Vec<u64> = r.topics.commands.iter().map(|c| c.seq).collect();
        assert_eq!(seqs, vec![0, 1]);
        assert_eq!(
            r.topics.commands[0].estimate_theta_o.to_bits(),
            f64::NAN.to_bits()
        );
    }

    #[test]
    fn a_directory_or_a_device_is_refused_saying_what_to_give() {
        let dir = tempfile::tempdir().unwrap();
        let err = read(dir.path()).err().unwrap().to_string();
        assert!(
            err.contains("is a directory; give the recording in it"),
            "{err}"
        );
        let err = read(Path::new("/dev/null")).err().unwrap().to_string();
        assert!(err.contains("is not a file"), "{err}");
    }

    #[test]
    fn a_missing_configuration_says_where_it_was_looked_for() {
        let dir = tempfile::tempdir().unwrap();
        let path = recording(dir.path(), &[command(0, 1000)]);
        std::fs::remove_file(dir.path().join("config.toml")).unwrap();
        let err = read(&path).err().unwrap().to_string();
        assert!(err.contains("config.toml beside the recording"), "{err}");
    }
}
