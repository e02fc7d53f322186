// A real Foxglove WebSocket client: subscribe to every channel, decode every message (ROS 2 CDR).
// Usage: node foxglove_client.js URL OUT.json [--stall-after N --stall-ms MS]
"use strict";
const crypto = require("crypto");
const fs = require("fs");
const WebSocket = require("ws");
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

const [url, outPath, ...rest] = process.argv.slice(2);
const opt = (name, dflt) => { const i = rest.indexOf(name); return i < 0 ? dflt : Number(rest[i + 1]); };
const stallAfter = opt("--stall-after", -1);
const stallMs = opt("--stall-ms", 0);

const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const channels = new Map(); // subscription id -> {topic, schemaName, reader}
const result = { protocol: null, channels: {}, messages: {}, errors: [], stalled_ms: 0, advertised: [], status: [] };
const known = new Set(); // channel ids already subscribed: a re-advertised channel is not subscribed twice
let received = 0;
let stalled = false;

client.on("open", () => { result.protocol = ws.protocol; });
client.on("error", (e) => { result.errors.push(String(e && e.message || e)); });
// foxglove-sdk 0.30 can refuse a subscription to a channel it has just advertised ("Unknown channel ID: N")
// when the channel is created while this client connects; a viewer then asks again, as a user would
const retries = new Map(); // channel id -> tries
client.on("status", (s) => {
  result.status.push(`${s.level}: ${s.message}`);
  const m = /Unknown channel ID: (\d+)/.exec(s.message);
  const id = m && Number(m[1]);
  if (id === null || !known.has(id) || (retries.get(id) || 0) >= 5) return;
  retries.set(id, (retries.get(id) || 0) + 1);
  setTimeout(() => {
    const old = [...channels].find(([, c]) => c.id === id);
    if (!old) return;
    channels.delete(old[0]); // the refused subscription id was never the server's
    channels.set(client.subscribe(id), old[1]);
  }, 50);
});
client.on("advertise", (list) => {
  for (const ch of list) {
    result.advertised.push(ch.topic);
    if (known.has(ch.id)) continue;
    known.add(ch.id);
    result.channels[ch.topic] = { encoding: ch.encoding, schemaName: ch.schemaName, schemaEncoding: ch.schemaEncoding, schema: ch.schema };
    let reader = null;
    try {
      reader = new MessageReader(parse(ch.schema, { ros2: true }));
    } catch (e) { result.errors.push(`${ch.topic}: schema: ${e.message}`); }
    const sub = client.subscribe(ch.id);
    channels.set(sub, { id: ch.id, topic: ch.topic, reader });
    result.messages[ch.topic] = [];
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const ch = channels.get(subscriptionId);
  if (!ch) return;
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  const entry = { t: timestamp.toString(), md5: crypto.createHash("md5").update(bytes).digest("hex"), n: bytes.length };
  try {
    const msg = ch.reader.readMessage(bytes);
    if (msg.header) entry.stamp = `${msg.header.stamp.sec}.${String(msg.header.stamp.nanosec).padStart(9, "0")}`;
    if (msg.format !== undefined) {
      entry.format = msg.format;
      const d = msg.data; // JPEG: read the SOF0 size
      for (let i = 2; i + 8 < d.length; ) {
        if (d[i] !== 0xff) break;
        const marker = d[i + 1], len = (d[i + 2] << 8) | d[i + 3];
        if (marker >= 0xc0 && marker <= 0xc3) { entry.h = (d[i + 5] << 8) | d[i + 6]; entry.w = (d[i + 7] << 8) | d[i + 8]; break; }
        i += 2 + len;
      }
    }
  } catch (e) { result.errors.push(`${ch.topic}: decode: ${e.message}`); }
  result.messages[ch.topic].push(entry);
  received += 1;
  if (received === stallAfter && stallMs > 0 && !stalled) {
    stalled = true;
    ws._socket.pause(); // stop reading: the server's socket buffer and backlog fill up
    const t0 = Date.now();
    setTimeout(() => { result.stalled_ms = Date.now() - t0; ws._socket.resume(); }, stallMs);
  }
});
let written = false;
function finish(code) {
  if (written) return;
  written = true;
  fs.writeFileSync(outPath, JSON.stringify(result));
  process.exit(code);
}
ws.on("close", () => finish(0));
ws.on("error", (e) => { result.errors.push(`websocket: ${e.message}`); finish(1); });
