// A Foxglove WebSocket client (@foxglove/ws-protocol over `ws`) that subscribes to the given
// topics, decodes every message it receives with the channel's ros2msg schema
// (@foxglove/rosmsg + @foxglove/rosmsg2-serialization) and prints one JSON line per message:
//   {"topic", "schemaName", "stamp": [sec, nanosec], "message": <decoded>}
// It retries the connection until the server is up, and exits 0 when the server closes (the
// run ended) or after TIMEOUT_S, 1 on an error or a message that does not decode.
//
//   node live_client.mjs ws://127.0.0.1:PORT TIMEOUT_S [--count] TOPIC ...
//
// --count: decode but print only {topic: count} at the end (a viewer's load without the
// client's own JSON output, for the bench).
import wsProtocol from "@foxglove/ws-protocol";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const [url, timeoutText, ...rest] = process.argv.slice(2);
const countOnly = rest[0] === "--count";
const wanted = countOnly ? rest.slice(1) : rest;
const counts = {};
const deadline = Date.now() + Number(timeoutText) * 1000;
let received = 0;

function replacer(_key, value) {
  if (typeof value === "bigint") return value.toString();
  if (ArrayBuffer.isView(value)) return Array.from(value);
  return value;
}

function connect() {
  // foxglove-sdk servers speak "foxglove.sdk.v1" (the same protocol as "foxglove.websocket.v1"
  // under a new name); the client library leaves the subprotocol to the socket
  const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  const client = new FoxgloveClient({ ws });
  const subscriptions = new Map();
  let opened = false;
  client.on("open", () => { opened = true; });
  const advertised = new Map();
  client.on("advertise", (channels) => {
    for (const channel of channels) {
      if (!wanted.includes(channel.topic)) continue;
      if (channel.encoding !== "cdr" || channel.schemaEncoding !== "ros2msg") {
        console.error(`${channel.topic}: ${channel.encoding}/${channel.schemaEncoding}`);
        process.exit(1);
      }
      const reader = new MessageReader(parse(channel.schema, { ros2: true }));
      advertised.set(channel.id, { channel, reader });
      subscriptions.set(client.subscribe(channel.id), { channel, reader });
    }
  });
  client.on("unadvertise", (ids) => { for (const id of ids) advertised.delete(id); });
  // foxglove-sdk can advertise a channel to a client a moment before it accepts subscriptions
  // to it ("Unknown channel ID: N" for a channel it has just advertised; 3 of 17 runs lost a
  // whole topic so, measured): subscribe again while the channel is still advertised
  client.on("status", ({ message }) => {
    const match = /Unknown channel ID: (\d+)/.exec(message ?? "");
    if (!match) return;
    const id = Number(match[1]);
    setTimeout(() => {
      const entry = advertised.get(id);
      if (entry) subscriptions.set(client.subscribe(id), entry);
    }, 20);
  });
  client.on("message", ({ subscriptionId, data }) => {
    const entry = subscriptions.get(subscriptionId);
    if (!entry) return;
    let message;
    try {
      message = entry.reader.readMessage(data);
    } catch (error) {
      console.error(`${entry.channel.topic}: cannot decode: ${error}`);
      process.exit(1);
    }
    received += 1;
    if (countOnly) {
      counts[entry.channel.topic] = (counts[entry.channel.topic] ?? 0) + 1;
      return;
    }
    const stamp = message.header?.stamp ?? message.markers?.[0]?.header?.stamp ?? null;
    process.stdout.write(JSON.stringify({ topic: entry.channel.topic,
      schemaName: entry.channel.schemaName, stamp: stamp && [stamp.sec, stamp.nanosec],
      message }, replacer) + "\n");
  });
  client.on("error", () => {});
  client.on("close", () => {
    if (!opened && Date.now() < deadline) {
      setTimeout(connect, 200);          // the server is not up yet
      return;
    }
    console.error(`live_client: connection closed after ${received} messages`);
    if (countOnly) console.log(JSON.stringify(counts));
    process.exit(0);
  });
}

setTimeout(() => {
  console.error(`live_client: timeout after ${received} messages`);
  if (countOnly) console.log(JSON.stringify(counts));
  process.exit(0);
}, Number(timeoutText) * 1000);
connect();
