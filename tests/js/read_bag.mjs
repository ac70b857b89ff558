// Read every .mcap file given with Foxglove's own libraries and decode every message:
// @mcap/core's indexed reader (what Foxglove uses to open a file), @foxglove/rosmsg to parse the
// ros2msg schemas, @foxglove/rosmsg2-serialization to decode the CDR payloads.
//
//   node read_bag.mjs FILE.mcap ...
//
// Prints one JSON object: {topics: {topic: {count, schema, checksum}}, statistics: {...}}, where
// `checksum` is a sum over the decoded messages of the numbers the Python test recomputes
// (header stamps, JointState's first position, the pose x of Odometry and of every marker,
// /clock). Exit 1 with a message on the first message that does not decode.
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";

function fileReadable(handle, size) {
  return {
    size: async () => BigInt(size),
    read: async (offset, length) => {
      const buffer = new Uint8Array(Number(length));
      await handle.read(buffer, 0, Number(length), Number(offset));
      return buffer;
    },
  };
}

function checksumOf(schemaName, msg) {
  let sum = 0;
  const stamp = msg.header?.stamp;
  if (stamp) sum += stamp.sec + stamp.nanosec * 1e-9;
  if (schemaName === "sensor_msgs/msg/JointState" && msg.position.length > 0) sum += msg.position[0];
  if (schemaName === "nav_msgs/msg/Odometry") sum += msg.pose.pose.position.x;
  if (schemaName === "visualization_msgs/msg/MarkerArray") {
    for (const marker of msg.markers) sum += marker.pose.position.x;
  }
  if (schemaName === "rosgraph_msgs/msg/Clock") sum += msg.clock.sec + msg.clock.nanosec * 1e-9;
  return sum;
}

const topics = {};
const statistics = {};
for (const path of process.argv.slice(2)) {
  const handle = await open(path, "r");
  const { size } = await handle.stat();
  const reader = await McapIndexedReader.Initialize({ readable: fileReadable(handle, size) });
  const readers = new Map();
  for (const [id, channel] of reader.channelsById) {
    const schema = reader.schemasById.get(channel.schemaId);
    if (schema.encoding !== "ros2msg" || channel.messageEncoding !== "cdr") {
      throw new Error(`${channel.topic}: schema ${schema.encoding}, messages ${channel.messageEncoding}`);
    }
    const text = new TextDecoder().decode(schema.data);
    readers.set(id, { reader: new MessageReader(parse(text, { ros2: true })), schema: schema.name });
    topics[channel.topic] ??= { count: 0, schema: schema.name, checksum: 0 };
  }
  for await (const message of reader.readMessages()) {
    const channel = reader.channelsById.get(message.channelId);
    const entry = readers.get(message.channelId);
    let decoded;
    try {
      decoded = entry.reader.readMessage(message.data);
    } catch (error) {
      console.error(`${path}: ${channel.topic} sequence ${message.sequence}: ${error}`);
      process.exit(1);
    }
    const t = topics[channel.topic];
    t.count += 1;
    t.checksum += checksumOf(entry.schema, decoded);
  }
  for (const [id, count] of reader.statistics?.channelMessageCounts ?? []) {
    const topic = reader.channelsById.get(id).topic;
    statistics[topic] = (statistics[topic] ?? 0) + Number(count);
  }
  await handle.close();
}
console.log(JSON.stringify({ topics, statistics }));
