//! Recording tests: round trip, determinism, truncation and corruption handling, decode errors.

mod common;

use std::{collections::BTreeMap, io::Cursor};

use gaussloc::{
    msgs::{self, CameraInfo, EllipsoidEstimate, GaussianEllipse, Header, Image, RosMessage, Time},
    qos::{Durability, QosSpec, Reliability},
    recording::{
        Compression, RecordedMessage, RecordingError, RecordingReader, RecordingWriter,
        Rosbag2Version, WriterOptions, summary,
    },
};

/// What was written, in order: (topic, log time, publish time, payload).
type Written = Vec<(String, u64, u64, Vec<u8>)>;

fn stamp(i: u64) -> u64 {
    1_700_000_000_000_000_000 + i * 33_333_333
}

/// Writes `frames` frames on four topics; images are 80×60 with frame-dependent noise so that
/// zstd cannot squeeze chunks to nothing.
fn write_sample<W: std::io::Write + std::io::Seek>(
    output: W,
    options: WriterOptions,
    frames: u64,
) -> (W, Written) {
    let mut w = RecordingWriter::new(output, options).unwrap();
    let img = w
        .add_topic::<Image>("/camera/image_raw", &QosSpec::sensor_data())
        .unwrap();
    let info = w
        .add_topic::<CameraInfo>("/camera/camera_info", &QosSpec::reliable(10))
        .unwrap();
    let ell = w
        .add_topic::<GaussianEllipse>("/gaussloc/ellipse", &QosSpec::reliable(10))
        .unwrap();
    let est = w
        .add_topic::<EllipsoidEstimate>(
            "/gaussloc/ellipsoid",
            &QosSpec::reliable(1).with_durability(Durability::TransientLocal),
        )
        .unwrap();
    let mut written = Written::new();
    let mut rng = 0x9e37_79b9_u32;
    for i in 0..frames {
        let t = stamp(i);
        let header = Header::new(Time::from_nanos(t), "camera_optical");
        let data: Vec<u8> = (0..80 * 60)
            .map(|_| {
                rng = rng.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (rng >> 24) as u8
            })
            .collect();
        let image = Image::mono8(header.clone(), 80, 60, data);
        w.write(&img, t + 1000, t, &image).unwrap();
        written.push((
            "/camera/image_raw".into(),
            t + 1000,
            t,
            msgs::encode(&image),
        ));
        let ci = CameraInfo::pinhole(header.clone(), 80, 60, 100.0, 100.0, 39.5, 29.5);
        w.write(&info, t + 2000, t, &ci).unwrap();
        written.push(("/camera/camera_info".into(), t + 2000, t, msgs::encode(&ci)));
        let e = GaussianEllipse::from_gaussian(
            header.clone(),
            [40.0 + i as f64, 30.0],
            [25.0, 3.0, 3.0, 16.0],
            0.8,
            80,
            60,
        );
        // write_raw with a payload we encoded ourselves.
        let bytes = msgs::encode(&e);
        w.write_raw(&ell, t + 3000, t, &bytes).unwrap();
        written.push(("/gaussloc/ellipse".into(), t + 3000, t, bytes));
        if i % 4 == 3 {
            let est_msg = EllipsoidEstimate {
                header: Header::new(header.stamp, "world"),
                num_views: i as u32,
                ..Default::default()
            };
            w.write(&est, t + 4000, t, &est_msg).unwrap();
            written.push((
                "/gaussloc/ellipsoid".into(),
                t + 4000,
                t,
                msgs::encode(&est_msg),
            ));
        }
    }
    (w.finish().unwrap(), written)
}

fn small_chunks() -> WriterOptions {
    WriterOptions {
        chunk_size: 8 * 1024,
        ..WriterOptions::default()
    }
}

fn sample_bytes(options: WriterOptions, frames: u64) -> (Vec<u8>, Written) {
    let (cursor, written) = write_sample(Cursor::new(Vec::new()), options, frames);
    (cursor.into_inner(), written)
}

fn read_all(bytes: &[u8]) -> Vec<Result<RecordedMessage, RecordingError>> {
    RecordingReader::new(Cursor::new(bytes)).collect()
}

fn assert_same(read: &[RecordedMessage], written: &[(String, u64, u64, Vec<u8>)]) {
    assert_eq!(read.len(), written.len());
    for (r, (topic, log, publish, data)) in read.iter().zip(written) {
        assert_eq!(&r.topic, topic);
        assert_eq!(r.log_time, *log);
        assert_eq!(r.publish_time, *publish);
        assert_eq!(&r.data, data, "{topic}");
        assert_eq!(r.message_encoding, "cdr");
    }
}

#[test]
fn round_trip_several_topics() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rt.mcap");
    let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let (_, written) = write_sample(file, WriterOptions::default(), 12);
    let read: Vec<RecordedMessage> = RecordingReader::open(&path)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_same(&read, &written);

    // Typed decoding, schema names, per-channel sequences from 1.
    let mut sequences: BTreeMap<&str, u32> = BTreeMap::new();
    for m in &read {
        let seq = sequences.entry(m.topic.as_str()).or_insert(0);
        *seq += 1;
        assert_eq!(m.sequence, *seq, "{}", m.topic);
        match m.topic.as_str() {
            "/camera/image_raw" => {
                assert_eq!(m.schema_name, Image::TYPE_NAME);
                let img = m.decode::<Image>().unwrap();
                assert_eq!((img.width, img.height), (80, 60));
                assert_eq!(img.header.stamp.to_nanos(), m.publish_time);
            }
            "/camera/camera_info" => {
                assert_eq!(m.decode::<CameraInfo>().unwrap().k[2], 39.5);
            }
            "/gaussloc/ellipse" => {
                let e = m.decode::<GaussianEllipse>().unwrap();
                assert_eq!(e.image_width, 80);
            }
            "/gaussloc/ellipsoid" => {
                assert_eq!(
                    m.decode::<EllipsoidEstimate>().unwrap().header.frame_id,
                    "world"
                );
            }
            other => panic!("unexpected topic {other}"),
        }
    }
    assert_eq!(sequences["/gaussloc/ellipsoid"], 3);
}

#[test]
fn summary_reports_topics_counts_and_time_range() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.mcap");
    let file = std::fs::File::create(&path).unwrap();
    let (_, written) = write_sample(file, small_chunks(), 8);
    let s = summary(&path).unwrap();
    assert_eq!(s.message_count, written.len() as u64);
    assert_eq!(s.time_range, Some((stamp(0) + 1000, stamp(7) + 4000)));
    let topics: Vec<(&str, &str, u64)> = s
        .topics
        .iter()
        .map(|t| (t.topic.as_str(), t.schema_name.as_str(), t.message_count))
        .collect();
    assert_eq!(
        topics,
        [
            ("/camera/camera_info", "sensor_msgs/msg/CameraInfo", 8),
            ("/camera/image_raw", "sensor_msgs/msg/Image", 8),
            ("/gaussloc/ellipse", "gaussloc_msgs/msg/GaussianEllipse", 8),
            (
                "/gaussloc/ellipsoid",
                "gaussloc_msgs/msg/EllipsoidEstimate",
                2
            ),
        ]
    );
    assert_eq!(s.topics[1].qos, Some(QosSpec::sensor_data()));
    assert_eq!(
        s.topics[0].qos.map(|q| q.reliability),
        Some(Reliability::Reliable)
    );
    assert!(s.topics.iter().all(|t| t.schema_encoding == "ros2msg"));
    assert_eq!(s.read_error, None);
}

/// Bag format 8 (what Humble's rosbag2 reads) writes QoS policies as rmw's numbers, in the
/// channels and in `serialized_metadata` (there as a string holding the YAML, as rosbag2's
/// emitter writes it, and with `version: 8`); format 9 by name, the profiles nested. Both read
/// back as the QoS written, and the messages are the same bytes.
#[test]
fn bag_format_8_writes_qos_policies_as_numbers() {
    let with = |rosbag2_version| WriterOptions {
        rosbag2_version,
        ..WriterOptions::default()
    };
    let (v8, written8) = sample_bytes(with(Rosbag2Version::V8), 3);
    let (v9, written9) = sample_bytes(with(Rosbag2Version::V9), 3);
    assert_eq!(written8, written9);
    let read8: Vec<RecordedMessage> = read_all(&v8).into_iter().map(Result::unwrap).collect();
    assert_same(&read8, &written8);

    let channels = common::channel_qos;
    let images8 = &channels(&v8)["/camera/image_raw"];
    let images9 = &channels(&v9)["/camera/image_raw"];
    assert!(
        images8.starts_with("- history: 1\n  depth: 5\n  reliability: 2\n  durability: 2\n"),
        "{images8}"
    );
    assert!(images8.contains("\n  liveliness: 1\n"), "{images8}");
    assert!(images9.contains("reliability: best_effort"), "{images9}");
    let latched = &channels(&v8)["/gaussloc/ellipsoid"];
    assert!(
        latched.contains("reliability: 1\n  durability: 1\n"),
        "{latched}"
    );
    for (name, bytes) in [("8", &v8), ("9", &v9)] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.mcap");
        std::fs::write(&path, bytes).unwrap();
        let s = summary(&path).unwrap();
        let qos: Vec<_> = s.topics.iter().map(|t| t.qos).collect();
        assert_eq!(qos[1], Some(QosSpec::sensor_data()), "format {name}");
        assert_eq!(
            qos[3],
            Some(QosSpec::reliable(1).with_durability(Durability::TransientLocal)),
            "format {name}"
        );
    }

    let metadata = |bytes: &[u8]| -> String {
        let records = mcap::read::LinearReader::new(bytes).unwrap();
        let mut found = None;
        for record in records {
            if let mcap::records::Record::Metadata(m) = record.unwrap() {
                found = Some(m.metadata["serialized_metadata"].clone());
            }
        }
        found.unwrap()
    };
    let meta8 = metadata(&v8);
    assert!(meta8.starts_with("version: 8\n"), "{meta8}");
    assert!(
        meta8.contains(
            "    offered_qos_profiles: \"- history: 1\\n  depth: 5\\n  reliability: 2\\n"
        ),
        "{meta8}"
    );
    let meta9 = metadata(&v9);
    assert!(meta9.starts_with("version: 9\n"), "{meta9}");
    assert!(
        meta9.contains("    offered_qos_profiles:\n    - history: keep_last\n"),
        "{meta9}"
    );
}

/// A recording cut short (a recorder that crashed: no summary section, no footer) is scanned:
/// the summary counts the messages that can be read and names the error that ended the scan.
/// Before, mcap's summary reader failed on the missing closing magic and so did `summary`.
#[test]
fn summary_of_a_recording_cut_short_counts_what_can_be_read() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cut.mcap");
    let file = std::fs::File::create(&path).unwrap();
    let (_, written) = write_sample(file, small_chunks(), 8);
    let bytes = std::fs::read(&path).unwrap();
    let data_end = bytes.len() * 3 / 4; // inside the data section: the chunks of 8 frames
    std::fs::write(&path, &bytes[..data_end]).unwrap();
    let readable = RecordingReader::open(&path)
        .unwrap()
        .filter(|m| m.is_ok())
        .count() as u64;
    assert!(
        readable > 0 && readable < written.len() as u64,
        "{readable}"
    );
    let s = summary(&path).unwrap();
    assert_eq!(s.message_count, readable);
    assert_eq!(
        s.topics.iter().map(|t| t.message_count).sum::<u64>(),
        readable
    );
    let e = s.read_error.expect("the scan's error");
    assert!(e.contains("truncated"), "{e}");
}

/// The summary lists the topics in one order, run after run: two channels on one topic (bags
/// merged, with other QoS or types) in their channel ids' order. Before, they came in the
/// order of mcap's channel map, a `HashMap` whose order changes with each instance.
#[test]
fn summary_lists_channels_of_one_topic_in_file_order() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("channels.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&path).unwrap(),
    ))
    .unwrap();
    for i in 0..8u64 {
        let schema = w
            .add_schema(&format!("test_msgs/msg/T{i}"), "ros2msg", b"uint8 x")
            .unwrap();
        let channel = w
            .add_channel(schema, "/camera/image_raw", "cdr", &BTreeMap::new())
            .unwrap();
        for k in 0..=i {
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: k as u32,
                log_time: 10 * i + k,
                publish_time: 10 * i + k,
            };
            w.write_to_known_channel(&header, &[0, 1, 0, 0, 7]).unwrap();
        }
    }
    w.finish().unwrap();
    drop(w);
    for _ in 0..5 {
        let s = summary(&path).unwrap();
        let order: Vec<(String, u64)> = (s.topics.iter())
            .map(|t| (t.schema_name.clone(), t.message_count))
            .collect();
        let expected: Vec<(String, u64)> = (0..8u64)
            .map(|i| (format!("test_msgs/msg/T{i}"), i + 1))
            .collect();
        assert_eq!(order, expected);
    }
}

#[test]
fn output_is_byte_identical_across_writes() {
    for options in [
        WriterOptions::default(),
        small_chunks(),
        WriterOptions {
            compression: Compression::None,
            ..WriterOptions::default()
        },
        WriterOptions {
            compression: Compression::Zstd { level: 19 },
            rosbag2_metadata: false,
            ..small_chunks()
        },
    ] {
        let (a, _) = sample_bytes(options.clone(), 10);
        let (b, _) = sample_bytes(options.clone(), 10);
        assert!(a == b, "two writes differ with {options:?}");
    }
    // Files too (the file name is part of the rosbag2 metadata, so keep it).
    let dir1 = tempfile::tempdir().unwrap();
    let dir2 = tempfile::tempdir().unwrap();
    let paths = [dir1.path().join("x.mcap"), dir2.path().join("x.mcap")];
    for p in &paths {
        let mut w = RecordingWriter::create(p).unwrap();
        let t = w.add_topic::<Header>("/h", &QosSpec::default()).unwrap();
        for i in 0..100 {
            w.write(&t, i, i, &Header::new(Time::from_nanos(i), "f"))
                .unwrap();
        }
        w.finish().unwrap();
    }
    assert_eq!(
        std::fs::read(&paths[0]).unwrap(),
        std::fs::read(&paths[1]).unwrap()
    );
}

#[test]
fn truncated_files_yield_a_prefix_then_an_error() {
    let (bytes, written) = sample_bytes(small_chunks(), 24);
    let full: Vec<RecordedMessage> = read_all(&bytes).into_iter().map(Result::unwrap).collect();
    assert_same(&full, &written);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(summary.chunk_indexes.len() >= 5, "want several chunks");

    // Cut points: dense near the start and the end, every chunk boundary ± 1, and a stride.
    let mut cuts: Vec<usize> = (0..64).chain(bytes.len() - 200..bytes.len()).collect();
    for c in &summary.chunk_indexes {
        let start = c.chunk_start_offset as usize;
        let end = start + c.chunk_length as usize;
        cuts.extend([
            start - 1,
            start,
            start + 1,
            start + 40,
            end - 1,
            end,
            end + 1,
        ]);
    }
    cuts.extend((0..bytes.len()).step_by(997));
    cuts.sort_unstable();
    cuts.dedup();
    let mut partial_seen = false;
    for cut in cuts.into_iter().filter(|&c| c < bytes.len()) {
        // `take` bounds the loop: a reader that never ended would fail here instead of hanging.
        let items: Vec<_> = RecordingReader::new(Cursor::new(&bytes[..cut]))
            .take(full.len() + 2)
            .collect();
        let (last, messages) = items.split_last().expect("at least the error");
        let err = match last {
            Err(e) => e,
            Ok(_) => panic!("cut at {cut}: no error after {} messages", items.len()),
        };
        let messages: Vec<&RecordedMessage> = messages
            .iter()
            .map(|m| m.as_ref().expect("only the last item is an error"))
            .collect();
        assert!(messages.len() <= full.len());
        for (m, f) in messages.iter().zip(&full) {
            assert_eq!(*m, f, "cut at {cut}: not a prefix");
        }
        partial_seen |= !messages.is_empty() && messages.len() < full.len();
        match err {
            RecordingError::Corrupt { offset, .. } => {
                assert!(*offset <= cut as u64, "offset {offset} beyond cut {cut}");
                assert!(err.to_string().contains("bytes"), "{err}");
            }
            other => panic!("cut at {cut}: unexpected error {other}"),
        }
    }
    assert!(partial_seen);
}

#[test]
fn flipped_bytes_in_a_chunk_are_an_error() {
    let (bytes, _) = sample_bytes(small_chunks(), 24);
    let full: Vec<RecordedMessage> = read_all(&bytes).into_iter().map(Result::unwrap).collect();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    for (k, chunk) in summary.chunk_indexes.iter().enumerate() {
        let start = chunk.chunk_start_offset as usize;
        let len = chunk.chunk_length as usize;
        // Compressed records, uncompressed size and CRC: no message of the chunk is delivered.
        // Record layout: opcode (1), length (8), start time (8), end time (8), size (8), crc (4).
        for pos in [start + len / 2, start + len - 1, start + 25, start + 33] {
            let mut corrupt = bytes.clone();
            corrupt[pos] ^= 0x5a;
            let items: Vec<_> = RecordingReader::new(Cursor::new(&corrupt))
                .take(full.len() + 2)
                .collect();
            let errors = items.iter().filter(|i| i.is_err()).count();
            assert_eq!(errors, 1, "chunk {k}, byte {pos}: {errors} errors");
            assert!(items.last().unwrap().is_err(), "chunk {k}, byte {pos}");
            let good: Vec<&RecordedMessage> =
                items.iter().filter_map(|i| i.as_ref().ok()).collect();
            for (m, f) in good.iter().zip(&full) {
                assert_eq!(*m, f, "chunk {k}, byte {pos}");
            }
            let first_in_chunk = full
                .iter()
                .position(|m| m.log_time >= chunk.message_start_time)
                .unwrap();
            assert_eq!(good.len(), first_in_chunk, "chunk {k}, byte {pos}");
        }
        // The chunk's start time is not needed to read it: all messages come through intact,
        // then the data section CRC reports the corruption.
        let mut corrupt = bytes.clone();
        corrupt[start + 13] ^= 0x5a;
        let items: Vec<_> = RecordingReader::new(Cursor::new(&corrupt))
            .take(full.len() + 2)
            .collect();
        assert_eq!(items.len(), full.len() + 1);
        let err = items.last().unwrap().as_ref().unwrap_err();
        assert!(err.to_string().contains("CRC"), "{err}");
    }
}

/// Reads `bytes` as a file (the reader that reads on past damage through the chunk index).
fn read_as_file(bytes: &[u8]) -> Vec<Result<RecordedMessage, RecordingError>> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("damaged.mcap");
    std::fs::write(&path, bytes).unwrap();
    // `take` bounds the loop: a reader that never ended would fail here instead of hanging.
    RecordingReader::open(&path).unwrap().take(10_000).collect()
}

/// The chunk indexes of a recording, in file order.
fn chunks_of(bytes: &[u8]) -> Vec<mcap::records::ChunkIndex> {
    let mut chunks = mcap::Summary::read(bytes).unwrap().unwrap().chunk_indexes;
    chunks.sort_by_key(|c| c.chunk_start_offset);
    chunks
}

/// A file with damaged chunks (in the middle, the first, the last, two apart) yields every
/// other chunk's messages in file order, and in place of each damaged one an error naming its
/// offset, log times and topics; read as a stream, the first damage still ends it.
#[test]
fn a_file_is_read_on_past_damaged_chunks() {
    let (bytes, _) = sample_bytes(small_chunks(), 24);
    let full: Vec<RecordedMessage> = read_all(&bytes).into_iter().map(Result::unwrap).collect();
    let chunks = chunks_of(&bytes);
    assert!(chunks.len() >= 5, "want several chunks");
    let last = chunks.len() - 1;
    for damaged in [vec![2], vec![0], vec![last], vec![1, 3]] {
        let mut corrupt = bytes.clone();
        for &k in &damaged {
            let c = &chunks[k];
            corrupt[(c.chunk_start_offset + c.chunk_length / 2) as usize] ^= 0x5a;
        }
        let items = read_as_file(&corrupt);
        let mut expected = 0;
        let mut items = items.iter();
        for (k, c) in chunks.iter().enumerate() {
            let in_chunk = full
                .iter()
                .filter(|m| (c.message_start_time..=c.message_end_time).contains(&m.log_time));
            if damaged.contains(&k) {
                match items.next() {
                    Some(Err(
                        e @ RecordingError::DamagedChunk {
                            offset,
                            start_time,
                            end_time,
                            topics,
                            ..
                        },
                    )) => {
                        assert_eq!(*offset, c.chunk_start_offset, "{damaged:?}");
                        assert_eq!(
                            (*start_time, *end_time),
                            (c.message_start_time, c.message_end_time)
                        );
                        assert!(topics.contains(&"/camera/image_raw".to_string()), "{e}");
                        let text = e.to_string();
                        assert!(text.contains(&format!("byte offset {offset}")), "{text}");
                        assert!(
                            text.contains(" s to ") && text.contains("skipped"),
                            "{text}"
                        );
                    }
                    other => panic!("{damaged:?}, chunk {k}: {other:?}"),
                }
            } else {
                for m in in_chunk {
                    let got = items
                        .next()
                        .unwrap_or_else(|| panic!("{damaged:?}: ends early"));
                    assert_eq!(got.as_ref().unwrap(), m, "{damaged:?}, chunk {k}");
                    expected += 1;
                }
            }
        }
        assert!(items.next().is_none(), "{damaged:?}: more items");
        assert!(expected > 0 && expected < full.len());
        // From a stream there is no index to read on with.
        let streamed = read_all(&corrupt);
        assert!(streamed.last().unwrap().is_err());
        assert_eq!(streamed.iter().filter(|i| i.is_err()).count(), 1);
    }
}

/// Damage between chunks (a message index record whose length is garbage) loses no message:
/// the streaming reader's error is yielded, then the next chunk's messages from the index.
#[test]
fn damage_outside_the_chunks_loses_no_message() {
    let (bytes, _) = sample_bytes(small_chunks(), 24);
    let full: Vec<RecordedMessage> = read_all(&bytes).into_iter().map(Result::unwrap).collect();
    let chunks = chunks_of(&bytes);
    let c = &chunks[1];
    let after = (c.chunk_start_offset + c.chunk_length) as usize;
    assert_eq!(
        bytes[after],
        mcap::records::op::MESSAGE_INDEX,
        "a message index record follows the chunk"
    );
    let mut corrupt = bytes.clone();
    corrupt[after + 1..after + 9].copy_from_slice(&u64::MAX.to_le_bytes());
    let items = read_as_file(&corrupt);
    let errors: Vec<usize> = (items.iter().enumerate())
        .filter_map(|(i, m)| m.is_err().then_some(i))
        .collect();
    assert_eq!(errors.len(), 1, "{items:?}");
    assert!(matches!(
        items[errors[0]],
        Err(RecordingError::Corrupt { .. })
    ));
    let messages: Vec<&RecordedMessage> = items.iter().filter_map(|m| m.as_ref().ok()).collect();
    assert_eq!(messages.len(), full.len());
    assert!(messages.iter().zip(&full).all(|(m, f)| *m == f));
    // The error comes where the damage is: after the second chunk's messages.
    let before = full
        .iter()
        .filter(|m| m.log_time <= c.message_end_time)
        .count();
    assert_eq!(errors[0], before);
}

/// Flipped bytes anywhere in a file: no panic, the messages that come through are the
/// recording's own, in order, none twice, and the only ones lost are those of the chunk the
/// flip is in (a damaged chunk error names that chunk).
#[test]
fn flipped_bytes_anywhere_in_a_file_cost_at_most_their_own_chunk() {
    let (bytes, _) = sample_bytes(small_chunks(), 6);
    let full: Vec<RecordedMessage> = read_all(&bytes).into_iter().map(Result::unwrap).collect();
    let chunks = chunks_of(&bytes);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flipped.mcap");
    for pos in (0..bytes.len()).step_by(29) {
        let mut corrupt = bytes.clone();
        corrupt[pos] ^= 0xff;
        std::fs::write(&path, &corrupt).unwrap();
        let items: Vec<_> = RecordingReader::open(&path).unwrap().take(1000).collect();
        assert!(items.len() < 1000);
        let mut rest = full.iter();
        for m in items.iter().filter_map(|m| m.as_ref().ok()) {
            assert!(
                rest.any(|f| f == m),
                "byte {pos}: a message out of order, repeated or not in the recording"
            );
        }
        let hit = (chunks.iter()).find(|c| {
            (c.chunk_start_offset..c.chunk_start_offset + c.chunk_length).contains(&(pos as u64))
        });
        let lost = full
            .iter()
            .filter(|f| !items.iter().any(|m| m.as_ref().ok() == Some(f)));
        for f in lost {
            let c = hit.unwrap_or_else(|| panic!("byte {pos} (in no chunk) lost {f:?}"));
            assert!(
                (c.message_start_time..=c.message_end_time).contains(&f.log_time),
                "byte {pos}: lost a message of another chunk"
            );
        }
        for e in items.iter().filter_map(|m| m.as_ref().err()) {
            if let RecordingError::DamagedChunk { offset, .. } = e {
                assert_eq!(
                    Some(*offset),
                    hit.map(|c| c.chunk_start_offset),
                    "byte {pos}: {e}"
                );
            }
        }
    }
}

/// Damage to the summary section alone (a chunk index entry's offset): every message comes
/// through, then one error, and no chunk is reported lost. With a damaged chunk as well, the
/// summary (its CRC checked) is not trusted to read on with: the file is read as a stream.
#[test]
fn a_damaged_summary_is_not_used_to_read_on() {
    let (bytes, _) = sample_bytes(small_chunks(), 24);
    let full: Vec<RecordedMessage> = read_all(&bytes).into_iter().map(Result::unwrap).collect();
    let summary_start = mcap::read::footer(&bytes).unwrap().summary_start as usize;
    let in_summary = |needle: &[u8]| {
        summary_start
            + (bytes[summary_start..].windows(needle.len()))
                .position(|w| w == needle)
                .unwrap()
    };
    // The first chunk index record: opcode, length (8), start and end times (16), then
    // chunk_start_offset.
    let index_entry = in_summary(&[mcap::records::op::CHUNK_INDEX]) + 1 + 8 + 16;
    let mut corrupt = bytes.clone();
    corrupt[index_entry] ^= 0x01;
    let items = read_as_file(&corrupt);
    assert_eq!(items.len(), full.len() + 1, "{:?}", items.last());
    assert!(
        items[..full.len()]
            .iter()
            .zip(&full)
            .all(|(m, f)| m.as_ref().ok() == Some(f))
    );
    assert!(
        matches!(items.last(), Some(Err(RecordingError::Corrupt { .. }))),
        "{:?}",
        items.last()
    );
    // A letter of a schema name in the summary (it still parses) and a damaged chunk.
    let mut corrupt = bytes.clone();
    corrupt[in_summary(b"sensor_msgs/msg/Image") + 1] ^= 0x20;
    let c = &chunks_of(&bytes)[2];
    corrupt[(c.chunk_start_offset + c.chunk_length / 2) as usize] ^= 0x5a;
    let items = read_as_file(&corrupt);
    let before = full
        .iter()
        .filter(|m| m.log_time < c.message_start_time)
        .count();
    assert_eq!(items.len(), before + 1, "{:?}", items.last());
    assert!(items.last().unwrap().is_err());
}

/// A footer without a summary CRC (0, as rosbags writes it) has nothing to check it against:
/// the index is used to read on past a damaged chunk.
#[test]
fn a_summary_without_a_crc_is_used_to_read_on() {
    let (bytes, _) = sample_bytes(small_chunks(), 24);
    let full: Vec<RecordedMessage> = read_all(&bytes).into_iter().map(Result::unwrap).collect();
    let c = &chunks_of(&bytes)[2];
    let mut corrupt = bytes.clone();
    // The footer's summary_crc: the 4 bytes before the closing magic.
    let n = corrupt.len();
    corrupt[n - 8 - 4..n - 8].fill(0);
    corrupt[(c.chunk_start_offset + c.chunk_length / 2) as usize] ^= 0x5a;
    let items = read_as_file(&corrupt);
    let errors: Vec<_> = items.iter().filter_map(|m| m.as_ref().err()).collect();
    assert!(
        matches!(errors[..], [RecordingError::DamagedChunk { offset, .. }] if *offset == c.chunk_start_offset),
        "{errors:?}"
    );
    let in_chunk = (full.iter())
        .filter(|m| (c.message_start_time..=c.message_end_time).contains(&m.log_time))
        .count();
    assert_eq!(items.len() - 1, full.len() - in_chunk);
}

/// A named pipe is read as a stream: its first error ends it (reading on would open it again,
/// and wait for a writer that is gone).
#[test]
fn a_named_pipe_ends_at_its_first_error() {
    let (bytes, _) = sample_bytes(small_chunks(), 6);
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("pipe.mcap");
    assert!(
        std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let cut = bytes[..bytes.len() / 2].to_vec();
    let writer = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::write(&fifo, &cut).unwrap())
    };
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let items: Vec<_> = RecordingReader::open(&fifo).unwrap().take(1000).collect();
        tx.send(items).unwrap();
    });
    let items = rx
        .recv_timeout(std::time::Duration::from_secs(60))
        .expect("the reader ends");
    writer.join().unwrap();
    assert!(items.iter().any(|m| m.is_ok()));
    assert_eq!(items.iter().filter(|m| m.is_err()).count(), 1);
    assert!(items.last().unwrap().is_err());
}

#[test]
fn flipped_bytes_anywhere_never_panic() {
    let (bytes, _) = sample_bytes(small_chunks(), 6);
    for pos in (0..bytes.len()).step_by(53) {
        let mut corrupt = bytes.clone();
        corrupt[pos] ^= 0xff;
        let items: Vec<_> = RecordingReader::new(Cursor::new(&corrupt))
            .take(1000)
            .collect();
        assert!(items.len() < 1000);
        // At most one error, and it is the last item.
        let errors = items.iter().filter(|i| i.is_err()).count();
        assert!(errors <= 1);
        if errors == 1 {
            assert!(items.last().unwrap().is_err());
        }
    }
}

#[test]
fn decode_errors_name_the_topic() {
    let mut w = RecordingWriter::new(Cursor::new(Vec::new()), WriterOptions::default()).unwrap();
    let weird = w
        .add_topic_raw(
            "/weird",
            "other_pkg/msg/Thing",
            "int32 x\n",
            &QosSpec::default(),
        )
        .unwrap();
    w.write_raw(&weird, 1, 1, &[0, 1, 0, 0, 7, 0, 0, 0])
        .unwrap();
    let short = w
        .add_topic::<Header>("/short", &QosSpec::default())
        .unwrap();
    w.write_raw(&short, 2, 2, &[0, 1, 0, 0, 1]).unwrap();
    let bytes = w.finish().unwrap().into_inner();
    let msgs: Vec<RecordedMessage> = read_all(&bytes).into_iter().map(Result::unwrap).collect();

    let err = msgs[0].decode::<Header>().unwrap_err();
    assert!(
        matches!(err, RecordingError::SchemaMismatch { .. }),
        "{err}"
    );
    let text = err.to_string();
    assert!(
        text.contains("/weird") && text.contains("other_pkg/msg/Thing"),
        "{text}"
    );
    assert!(text.contains("offset"), "{text}");

    let err = msgs[1].decode::<Header>().unwrap_err();
    assert!(matches!(err, RecordingError::Decode { .. }), "{err}");
    assert!(err.to_string().contains("/short"), "{err}");
}

#[test]
fn unknown_encoding_and_missing_schema_are_decode_errors() {
    // A file written with the plain mcap writer: a JSON channel and a schemaless channel.
    let mut out = Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .create(&mut out)
            .unwrap();
        let sid = w
            .add_schema(
                Header::TYPE_NAME,
                "ros2msg",
                Header::definition().as_bytes(),
            )
            .unwrap();
        let json = w
            .add_channel(sid, "/json", "json", &BTreeMap::new())
            .unwrap();
        let none = w
            .add_channel(0, "/noschema", "cdr", &BTreeMap::new())
            .unwrap();
        for (channel_id, data) in [
            (json, b"{}".to_vec()),
            (none, msgs::encode(&Header::default())),
        ] {
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id,
                    sequence: 0,
                    log_time: 5,
                    publish_time: 5,
                },
                &data,
            )
            .unwrap();
        }
        w.finish().unwrap();
    }
    let bytes = out.into_inner();
    let msgs: Vec<RecordedMessage> = read_all(&bytes).into_iter().map(Result::unwrap).collect();
    assert_eq!(msgs.len(), 2);
    let err = msgs[0].decode::<Header>().unwrap_err();
    assert!(
        matches!(err, RecordingError::UnsupportedEncoding { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("/json"), "{err}");
    assert_eq!(msgs[1].schema_name, "");
    let err = msgs[1].decode::<Header>().unwrap_err();
    assert!(err.to_string().contains("/noschema"), "{err}");
}

#[test]
fn unchunked_and_uncompressed_files_are_read() {
    let mut out = Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new()
            .use_chunks(false)
            .create(&mut out)
            .unwrap();
        let sid = w
            .add_schema(Time::TYPE_NAME, "ros2msg", Time::definition().as_bytes())
            .unwrap();
        let ch = w.add_channel(sid, "/t", "cdr", &BTreeMap::new()).unwrap();
        for i in 0..3u64 {
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: 0,
                    log_time: i,
                    publish_time: i,
                },
                &msgs::encode(&Time::from_nanos(i)),
            )
            .unwrap();
        }
        w.finish().unwrap();
    }
    let bytes = out.into_inner();
    let decoded: Vec<Time> = read_all(&bytes)
        .into_iter()
        .map(|m| m.unwrap().decode::<Time>().unwrap())
        .collect();
    assert_eq!(decoded, [0, 1, 2].map(Time::from_nanos));
}

#[test]
fn missing_file_is_an_io_error_naming_the_path() {
    let err = RecordingReader::open("/nonexistent/dir/x.mcap")
        .err()
        .unwrap();
    assert!(matches!(err, RecordingError::Io { .. }));
    assert!(err.to_string().contains("/nonexistent/dir/x.mcap"));
    assert!(summary("/nonexistent/dir/x.mcap").is_err());
}

/// Files written by independent tools (`tests/python/make_mcap_fixtures.py`) read correctly.
#[test]
fn reads_files_written_by_rosbags_and_mcap_ros2() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/mcap");
    for name in ["rosbags.mcap", "mcap_ros2.mcap"] {
        let path = dir.join(name);
        let msgs: Vec<RecordedMessage> = RecordingReader::open(&path)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(msgs.len(), 6, "{name}");
        let mut images = 0;
        let mut ellipses = 0;
        for m in &msgs {
            match m.topic.as_str() {
                "/camera/image_raw" => {
                    let img = m.decode::<Image>().unwrap();
                    let i = images as u8;
                    assert_eq!(img.data, [0, 1, 2, 3, 0, 1, 2, 3].map(|x| 10 * i + x));
                    assert_eq!(img.header.stamp, Time::new(i32::from(i), 5));
                    assert_eq!(m.log_time, img.header.stamp.to_nanos() + 1000);
                    images += 1;
                }
                "/gaussloc/ellipse" => {
                    let e = m.decode::<GaussianEllipse>().unwrap();
                    assert_eq!(e.mean, [ellipses as f64, 2.0 * ellipses as f64]);
                    assert_eq!(e.header.frame_id, "cam");
                    assert!(m.decode::<Image>().is_err());
                    ellipses += 1;
                }
                other => panic!("{name}: unexpected topic {other}"),
            }
        }
        assert_eq!((images, ellipses), (3, 3), "{name}");
        let s = summary(&path).unwrap();
        assert_eq!(s.message_count, 6);
        assert_eq!(s.time_range, Some((1005, 2_000_001_005)));
        let qos: Vec<Option<QosSpec>> = s.topics.iter().map(|t| t.qos).collect();
        if name == "rosbags.mcap" {
            assert_eq!(qos, [Some(QosSpec::sensor_data()), None]);
        } else {
            assert_eq!(qos, [None, None]);
        }
    }
}

/// `create_atomic`: the file appears whole at `finish`, an unfinished writer leaves the earlier
/// file as it was and nothing beside it, a symbolic link is followed (the link kept) and an
/// existing file keeps its permissions; `/dev/null` (no regular file, no seeks) is refused.
#[test]
fn atomic_writes_replace_the_file_only_when_finished() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.mcap");
    let write = |path: &std::path::Path, finish: bool| {
        let mut w = RecordingWriter::create_atomic(path, WriterOptions::default()).unwrap();
        let t = w.add_topic::<Header>("/h", &QosSpec::reliable(10)).unwrap();
        w.write(&t, 1, 1, &Header::default()).unwrap();
        if finish {
            w.finish().unwrap();
        }
    };
    write(&out, true);
    let first = std::fs::read(&out).unwrap();
    assert_eq!(read_all(&first).len(), 1);
    std::fs::set_permissions(&out, std::fs::Permissions::from_mode(0o640)).unwrap();
    write(&out, false); // dropped unfinished
    assert!(std::fs::read(&out).unwrap() == first);
    let names = |d: &std::path::Path| {
        let mut n: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        n.sort();
        n
    };
    assert_eq!(names(dir.path()), ["out.mcap"]);
    // Through a symbolic link: the target is replaced, the link stays, so do the permissions.
    let link = dir.path().join("link.mcap");
    std::os::unix::fs::symlink(&out, &link).unwrap();
    write(&link, true);
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    // The target holds the new recording (its rosbag2 metadata names the path written to).
    let through_link = std::fs::read(&out).unwrap();
    assert_eq!(read_all(&through_link).len(), 1);
    assert!(through_link != first);
    let mode = std::fs::metadata(&out).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o640);
    assert_eq!(names(dir.path()), ["link.mcap", "out.mcap"]);
    // No regular file (`gaussloc replay in.mcap -o /dev/null`): a clear error, not a panic in
    // the MCAP writer's seeks.
    let e = RecordingWriter::create_atomic("/dev/null", WriterOptions::default())
        .err()
        .unwrap();
    assert!(
        e.to_string().contains("/dev/null: not a regular file"),
        "{e}"
    );
    assert!(!std::fs::metadata("/dev/null").unwrap().is_file());
}

/// A write that fails (here `/dev/full`: "no space left on device") names the output file, as
/// the replay's error then does: a full disk is the output's, not the input's. Before, the
/// error named no file and the replay's context named only its input.
#[test]
fn a_failed_write_names_the_output_file() {
    let full = std::path::Path::new("/dev/full");
    if !full.exists() {
        return;
    }
    let img = Image {
        data: vec![7; 1 << 20],
        ..Image::default()
    };
    // The writer buffers: the error comes at some later call or at the end.
    let write = || -> Result<(), RecordingError> {
        let mut w = RecordingWriter::create_with_options(full, WriterOptions::default())?;
        let t = w.add_topic::<Image>("/camera/image_raw", &QosSpec::sensor_data())?;
        for i in 0..8 {
            w.write(&t, i, i, &img)?;
        }
        w.finish().map(drop)
    };
    let e = write().expect_err("writing to /dev/full fails");
    assert!(matches!(e, RecordingError::Write { .. }), "{e:?}");
    let text = e.to_string();
    assert!(text.contains("/dev/full"), "{text}");
}
