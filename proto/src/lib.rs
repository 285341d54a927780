//! The `selftransfer.v1` protocol (see `proto/selftransfer/v1/*.proto`) and the TensorBoard
//! event records, as Rust types generated at build time by protox and tonic-prost-build.

/// The project's versioned gRPC package.
pub mod v1 {
    tonic::include_proto!("selftransfer.v1");
}

/// The TensorFlow event records that TensorBoard's scalars, text and restart marks need.
pub mod tensorboard {
    tonic::include_proto!("tensorboard");
}

/// The encoded `FileDescriptorSet` of every .proto here, for gRPC server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/descriptor.bin"));

#[cfg(test)]
mod tests {
    use prost::Message;

    #[test]
    fn messages_round_trip_on_the_wire() {
        let spec = super::v1::EnvSpec {
            name: "pendulum".into(),
            observation_space: Some(super::v1::BoxSpace {
                low: vec![-1.0; 3],
                high: vec![1.0; 3],
            }),
            action_space: Some(super::v1::BoxSpace {
                low: vec![-2.0],
                high: vec![2.0],
            }),
            max_episode_steps: 200,
        };
        let bytes = spec.encode_to_vec();
        assert_eq!(super::v1::EnvSpec::decode(bytes.as_slice()).unwrap(), spec);
        let fds = prost_types_free_check(super::FILE_DESCRIPTOR_SET);
        assert!(fds > 0);
    }

    /// Counts the files in the descriptor set by decoding field 1 (repeated FileDescriptorProto).
    fn prost_types_free_check(bytes: &[u8]) -> usize {
        #[derive(Message)]
        struct Set {
            #[prost(bytes = "vec", repeated, tag = "1")]
            file: Vec<Vec<u8>>,
        }
        Set::decode(bytes).unwrap().file.len()
    }
}
