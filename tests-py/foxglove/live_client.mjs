// A Foxglove WebSocket client nobody in subtrack wrote, for `subtrack run`'s live view:
// @foxglove/ws-protocol's FoxgloveClient over the `ws` package. The foxglove SDK's server
// (0.30) names its protocol `foxglove.sdk.v1` (or `.v1.1`, with a schema table this client
// does not know) and refuses `foxglove.websocket.v1` with HTTP 400; `foxglove.sdk.v1` is
// the same protocol under a new name (Foxglove's discussion #1131; ws-protocol 0.7.5
// dropped the client's own subprotocol check for it), so this offers only that. It connects (retrying until the server listens), subscribes to every
// channel the server advertises, and writes what it receives to an MCAP file with
// @mcap/core's writer: each advertised channel as it was advertised (topic, schema name,
// schema encoding, schema, message encoding) and each message with the timestamp the
// server gave it. validate.mjs then checks that file against the official Foxglove
// schemas, and the Rust test compares it with replay's output.
//
// Usage: node live_client.mjs ws://HOST:PORT OUT.mcap [MAX_SECONDS]
// Ends when the server closes the connection (or after MAX_SECONDS, default 120), and
// prints one JSON line: {connected, channels: [...], messages, by_topic}. Exit status 0
// when it connected and the server closed the connection, 1 otherwise, 2 on usage.
import { createRequire } from "node:module";
import { openSync, writeSync, closeSync } from "node:fs";

const require = createRequire(import.meta.url);
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const { McapWriter } = require("@mcap/core");
const WebSocket = require("ws");

const [url, out, maxArg] = process.argv.slice(2);
if (url == null || out == null) {
  console.error("usage: node live_client.mjs ws://HOST:PORT OUT.mcap [MAX_SECONDS]");
  process.exit(2);
}
const SUBPROTOCOL = "foxglove.sdk.v1";
const deadline = Date.now() + 1000 * Number(maxArg ?? 120);

// Synchronous appends: @mcap/core awaits each write, the order is the call order.
const fd = openSync(out, "w");
let pos = 0n;
const writer = new McapWriter({
  writable: {
    position: () => pos,
    write: async (buf) => {
      writeSync(fd, buf);
      pos += BigInt(buf.byteLength);
    },
  },
  useChunks: false,
});
let chain = writer.start({ profile: "", library: "live_client.mjs" });
const enqueue = (f) => (chain = chain.then(f));

const summary = { connected: false, closed_by_server: false, channels: [], messages: 0, by_topic: {}, errors: [], resubscribed: 0 };
const bySubscription = new Map(); // subscription id -> mcap channel id, topic
const byChannel = new Map(); // server channel id -> the same entry
const encoder = new TextEncoder();

function schemaBytes(ch) {
  // Binary schemas (protobuf descriptors) travel base64-encoded; text ones as text.
  if (ch.schemaEncoding === "protobuf" || ch.schemaEncoding === "flatbuffer") {
    return new Uint8Array(Buffer.from(ch.schema, "base64"));
  }
  return encoder.encode(ch.schema);
}

function schemaEncoding(ch) {
  if (ch.schemaEncoding != null) return ch.schemaEncoding;
  // Protocol v1 without schemaEncoding: the encoding's conventional schema encoding.
  return { protobuf: "protobuf", json: "jsonschema" }[ch.encoding] ?? "";
}

function finish(code) {
  enqueue(() => writer.end());
  chain.then(
    () => {
      closeSync(fd);
      console.log(JSON.stringify(summary));
      process.exit(code);
    },
    (e) => {
      console.error(`writing ${out}: ${e.message}`);
      process.exit(1);
    },
  );
}

function connect() {
  const ws = new WebSocket(url, [SUBPROTOCOL]);
  const client = new FoxgloveClient({ ws });
  let opened = false;
  client.on("open", () => {
    opened = true;
    summary.connected = true;
  });
  client.on("error", (e) => {
    // Before the server listens: connection refused, retried on close. After: kept.
    if (opened && summary.errors.length < 10) summary.errors.push(String(e?.message ?? e));
  });
  client.on("status", (s) => {
    // The server's warnings and errors, kept. "Unknown channel ID": the SDK (0.30,
    // ConnectedClient::advertise_channels) queues an advertisement before it records the
    // channel as advertised to this client, so a subscription that comes back inside
    // that window is refused and the channel would stay silent: subscribe again.
    const unknown = /Unknown channel ID: (\d+)/.exec(s.message);
    const entry = unknown && byChannel.get(Number(unknown[1]));
    if (entry != null) {
      summary.resubscribed += 1;
      setTimeout(() => bySubscription.set(client.subscribe(Number(unknown[1])), entry), 20);
    } else if (summary.errors.length < 10) {
      summary.errors.push(`status ${s.level}: ${s.message}`);
    }
  });
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      summary.channels.push({
        topic: ch.topic,
        encoding: ch.encoding,
        schemaName: ch.schemaName,
        schemaEncoding: schemaEncoding(ch),
      });
      const sub = client.subscribe(ch.id);
      const entry = { topic: ch.topic, id: null };
      bySubscription.set(sub, entry);
      byChannel.set(ch.id, entry);
      enqueue(async () => {
        const schemaId = await writer.registerSchema({
          name: ch.schemaName,
          encoding: schemaEncoding(ch),
          data: schemaBytes(ch),
        });
        entry.id = await writer.registerChannel({
          schemaId,
          topic: ch.topic,
          messageEncoding: ch.encoding,
          metadata: new Map(),
        });
      });
    }
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const entry = bySubscription.get(subscriptionId);
    if (entry == null) return;
    const bytes = new Uint8Array(data.buffer.slice(data.byteOffset, data.byteOffset + data.byteLength));
    summary.messages += 1;
    summary.by_topic[entry.topic] = (summary.by_topic[entry.topic] ?? 0) + 1;
    const sequence = summary.messages;
    enqueue(() =>
      writer.addMessage({ channelId: entry.id, sequence, logTime: timestamp, publishTime: timestamp, data: bytes }),
    );
  });
  client.on("close", () => {
    if (opened) {
      summary.closed_by_server = true;
      finish(0);
    } else if (Date.now() < deadline) {
      setTimeout(connect, 100);
    } else {
      finish(1);
    }
  });
}

setTimeout(() => finish(1), Math.max(0, deadline - Date.now())).unref();
connect();
