//! Write synthetic runs through BagWriter, read them back, compare every item.

use std::path::PathBuf;

use crate::testing::{synthetic_task, write_synthetic_run, Fate, SyntheticEpisode as E, SyntheticRun};
use crate::{bag_info, read_dataset, read_dataset_with, Compression, Error, ReadOptions, WriterOptions};
use macfn_msgs::payload::ActMode;

fn mixed_episodes() -> Vec<E> {
    vec![
        E::complete(5),
        E::with(3, Fate::Aborted),
        E::complete(1),
        E::with(4, Fate::MissingAction { agent: 1, t: 2 }),
        E { steps: 6, mode: ActMode::Greedy, fate: Fate::Complete },
        E::with(3, Fate::MissingObs { agent: 0, t: 3 }),
        E::with(2, Fate::NanState { t: 1 }),
        E::with(2, Fate::NoStart),
        E::complete(2),
        E::with(3, Fate::NoEnd),
    ]
}

#[test]
fn round_trip_every_field_and_skips_counted() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run_0.mcap");
    let expected = write_synthetic_run(&path, 2, &mixed_episodes()).unwrap();
    assert_eq!(expected.len(), 4);
    let ds = read_dataset(std::slice::from_ref(&path)).unwrap();
    assert_eq!(*ds.task, synthetic_task(2));
    // Every decoded field (states, obs, actions, rewards, seed, mode, ret) as written.
    assert_eq!(ds.episodes, expected);
    assert_eq!(ds.episodes[0].states.len(), 6);
    assert_eq!(ds.episodes[0].actions[1].len(), 5);
    assert_eq!(ds.skipped_aborted, 1);
    assert_eq!(ds.skipped_incomplete, 5, "{:#?}", ds.warnings);
    assert_eq!(ds.files, vec![path.clone()]);
    let w = ds.warnings.join("\n");
    let file = path.display().to_string();
    assert!(w.contains(&format!("{file}: episode 3 (command 1): incomplete: action of agent 1 missing at t=2")), "{w}");
    assert!(w.contains("episode 5 (command 1): incomplete: observation of agent 0 missing at t=3"), "{w}");
    assert!(w.contains("episode 6 (command 1): incomplete: state at t=1 has non-finite"), "{w}");
    assert!(w.contains("episode 7 (command 1): end event without start event"), "{w}");
    assert!(w.contains("episode 9 (command 1): no end event"), "{w}");
    // The NaN state is counted once as a malformed message besides the episode it breaks.
    assert!(w.contains(&format!("{file}: 1 step message(s) are not the task's width of finite values and were skipped (the first: state at stamp 7.010000000 has non-finite entry 1 (NaN))")), "{w}");
    assert_eq!(ds.skipped_undecodable, 1);
    assert_eq!(ds.warnings.len(), 6, "{w}");

    let sample = read_dataset_with(std::slice::from_ref(&path), &ReadOptions::sample_only()).unwrap();
    assert_eq!(sample.episodes.len(), 3);
    assert_eq!(sample.skipped_mode, 1);
    assert!(sample.episodes.iter().all(|e| e.mode == ActMode::Sample));

    let info = bag_info(&path).unwrap();
    assert!(info.closed_properly);
    assert_eq!(info.profile, "ros2");
    assert_eq!((info.episodes_complete, info.episodes_aborted, info.episodes_incomplete), (4, 1, 5));
    let obs1 = info.topics.iter().find(|t| t.topic == "/agent_1/observation").unwrap();
    assert_eq!(obs1.type_name, "sensor_msgs/msg/JointState");
    // obs at t = 0..=T for every episode, the aborted one too; 5+1 for the cut-off ones.
    assert_eq!(obs1.message_count, [6, 4, 2, 5, 7, 4, 3, 3, 3, 4].iter().sum::<u64>());
    assert_eq!(info.topics.iter().map(|t| t.message_count).sum::<u64>(), info.message_count);
    assert!(info.duration_ns() > 0);
    let text = info.to_string();
    assert!(text.contains("/agent_1/observation") && text.contains("4 complete, 1 aborted, 5 incomplete"), "{text}");
}

#[test]
fn file_has_ros2_profile_statistics_and_rosbag2_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.mcap");
    write_synthetic_run(&path, 2, &[E::complete(3)]).unwrap();
    let buf = std::fs::read(&path).unwrap();
    let summary = mcap::read::Summary::read(&buf).unwrap().unwrap();
    let stats = summary.stats.as_ref().expect("statistics record");
    assert!(stats.message_count > 0);
    assert!(!summary.chunk_indexes.is_empty());
    assert!(summary.chunk_indexes.iter().all(|c| c.compression == "zstd"));
    let idx = summary.metadata_indexes.iter().find(|m| m.name == "rosbag2").expect("rosbag2 in metadata index");
    let md = mcap::read::metadata(&buf, idx).unwrap();
    let yaml = &md.metadata["serialized_metadata"];
    for key in [
        "version: 9",
        "storage_identifier: mcap",
        "ros_distro: jazzy",
        "relative_file_paths:",
        "- path: a.mcap",
        "name: /agent_1/action",
        "custom_data:",
        "compression_format:",
    ] {
        assert!(yaml.contains(key), "missing {key} in\n{yaml}");
    }
    assert!(yaml.contains(&format!("message_count: {}", stats.message_count)));
    // The bare node that rosbag2's MCAP storage plugin decodes (yaml.hpp), not metadata.yaml's wrapper.
    assert!(yaml.starts_with("version: 9\n"), "{yaml}");
    let m = crate::BagMetadata::from_yaml(yaml).unwrap();
    assert_eq!(m.message_count, stats.message_count);
    assert_eq!((m.starting_time_ns, m.duration_ns), (stats.message_start_time, stats.message_end_time - stats.message_start_time));
    assert_eq!(m.relative_file_paths, ["a.mcap"]);
    assert_eq!(m.files.len(), 1);
    assert_eq!(m.files[0].message_count, stats.message_count);
    assert_eq!(m.topics_with_message_count.len(), summary.channels.len());
    for t in &m.topics_with_message_count {
        let ch = summary.channels.values().find(|c| c.topic == t.topic_metadata.name).unwrap();
        assert_eq!(Some(t.message_count), stats.channel_message_counts.get(&ch.id).copied(), "{}", ch.topic);
        assert_eq!(Some(t.topic_metadata.type_description_hash.as_str()), macfn_msgs::schema::type_hash_of(&t.topic_metadata.type_name));
    }
    for ch in summary.channels.values() {
        assert_eq!(ch.message_encoding, "cdr");
        let schema = ch.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "ros2msg");
        assert_eq!(schema.data.as_ref(), macfn_msgs::schema::definition_of(&schema.name).unwrap().as_bytes());
        assert!(ch.metadata["offered_qos_profiles"].starts_with("- history: keep_last\n"));
        assert_eq!(Some(ch.metadata["topic_type_hash"].as_str()), macfn_msgs::schema::type_hash_of(&schema.name));
        assert!(ch.metadata["topic_type_hash"].starts_with("RIHS01_"));
    }
    let task = summary.channels.values().find(|c| c.topic == "/macfn/task").unwrap();
    assert!(task.metadata["offered_qos_profiles"].contains("durability: transient_local"));
}

#[test]
fn two_bags_merge() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    let ea = write_synthetic_run(&a, 2, &[E::complete(2), E::with(2, Fate::Aborted)]).unwrap();
    let mut run = SyntheticRun::new(2, vec![E::complete(3), E::complete(1)]);
    run.command = 2;
    run.first_episode = 10;
    run.writer = WriterOptions { compression: Compression::None, chunk_size: 512 };
    let eb = run.write(&b).unwrap();
    let ds = read_dataset(&[a.clone(), b.clone()]).unwrap();
    let all: Vec<_> = ea.into_iter().chain(eb).collect();
    assert_eq!(ds.episodes, all);
    assert_eq!(ds.episodes[1].file, b);
    assert_eq!(ds.skipped_aborted, 1);
    assert_eq!(ds.files, vec![a, b]);
}

#[test]
fn task_mismatch_names_both_files_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    write_synthetic_run(&a, 2, &[E::complete(2)]).unwrap();
    let mut run = SyntheticRun::new(2, vec![E::complete(2)]);
    run.task.action_high[1][0] = 2.0;
    run.write(&b).unwrap();
    let err = read_dataset(&[a.clone(), b.clone()]).unwrap_err();
    assert!(matches!(err, Error::TaskMismatch { field: "action_high", .. }), "{err}");
    let msg = err.to_string();
    assert!(msg.contains(&a.display().to_string()) && msg.contains(&b.display().to_string()), "{msg}");

    let c = dir.path().join("c.mcap");
    write_synthetic_run(&c, 3, &[E::complete(2)]).unwrap();
    let err = read_dataset(&[a, c]).unwrap_err();
    assert!(matches!(err, Error::TaskMismatch { field: "n_agents", .. }), "{err}");
}

#[test]
fn killed_recorder_leaves_flushed_episodes_readable() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let mut run = SyntheticRun::new(2, vec![E::complete(4), E::with(2, Fate::Aborted), E::complete(3)]);
    run.writer.chunk_size = 4096;
    let expected = run.write_killed(&path).unwrap();
    let info = bag_info(&path).unwrap();
    assert!(!info.closed_properly);
    assert!(info.to_string().contains("Closed:    NO"));
    let ds = read_dataset(std::slice::from_ref(&path)).unwrap();
    assert_eq!(ds.episodes, expected);
    assert_eq!(ds.skipped_aborted, 1);
    assert!(ds.warnings.iter().any(|w| w.contains("not closed properly")), "{:?}", ds.warnings);
}

#[test]
fn missing_task_and_foreign_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    // A ros2 bag without /macfn/task.
    let path = dir.path().join("notask.mcap");
    let mut w = crate::BagWriter::create(&path, WriterOptions::default()).unwrap();
    let ch = w.add_channel("/chatter", "std_msgs/msg/String", &crate::QosProfileInfo::reliable(10)).unwrap();
    w.write(ch, 1, 5, 5, &macfn_msgs::cdr::encode(&macfn_msgs::StringMsg::new("hi"))).unwrap();
    w.finish().unwrap();
    let err = read_dataset(std::slice::from_ref(&path)).unwrap_err();
    assert!(matches!(err, Error::NoTask { .. }) && err.to_string().contains("notask.mcap"), "{err}");
    assert!(bag_info(&path).unwrap().task.is_none());

    // Unknown types are refused by the writer.
    let mut w = crate::BagWriter::create(dir.path().join("x.mcap"), WriterOptions::default()).unwrap();
    assert!(matches!(w.add_channel("/x", "foo_msgs/msg/Bar", &crate::QosProfileInfo::latched()), Err(Error::UnknownType { .. })));

    // Not MCAP.
    let txt = dir.path().join("notes.txt");
    std::fs::write(&txt, "hello").unwrap();
    let err = bag_info(&txt).unwrap_err();
    assert!(matches!(err, Error::NotMcap { .. }) && err.to_string().contains("notes.txt"), "{err}");
    assert!(matches!(read_dataset(&[PathBuf::from("/nonexistent/x.mcap")]), Err(Error::Io { .. })));
    assert!(matches!(read_dataset(&[]), Err(Error::NoFiles)));

    // Wrong profile.
    let p = dir.path().join("plain.mcap");
    let mut m = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&p).unwrap())).unwrap();
    m.finish().unwrap();
    drop(m);
    let err = bag_info(&p).unwrap_err();
    assert!(matches!(err, Error::Profile { .. }), "{err}");

    // A contract topic with a foreign type.
    let p = dir.path().join("foreign.mcap");
    let mut w = crate::BagWriter::create(&p, WriterOptions::default()).unwrap();
    let ch = w.add_channel("/macfn/state", "std_msgs/msg/String", &crate::QosProfileInfo::reliable(10)).unwrap();
    w.write(ch, 1, 5, 5, &macfn_msgs::cdr::encode(&macfn_msgs::StringMsg::new("hi"))).unwrap();
    w.finish().unwrap();
    let err = bag_info(&p).unwrap_err();
    assert!(matches!(err, Error::Schema { .. }) && err.to_string().contains("/macfn/state"), "{err}");

    // Undecodable CDR on a contract topic: skipped and said (here the bag has no task besides).
    let p = dir.path().join("badcdr.mcap");
    let mut w = crate::BagWriter::create(&p, WriterOptions::default()).unwrap();
    let ch = w.add_channel("/macfn/state", "sensor_msgs/msg/JointState", &crate::QosProfileInfo::reliable(10)).unwrap();
    w.write(ch, 1, 5, 5, &[0, 1, 0, 0, 9, 9]).unwrap();
    w.finish().unwrap();
    let info = bag_info(&p).unwrap();
    assert!(info.warnings.iter().any(|w| w.contains("1 message(s) on /macfn/state did not decode")), "{:?}", info.warnings);
    let err = read_dataset(&[p]).unwrap_err();
    assert!(matches!(err, Error::NoTask { .. }), "{err}");
}
