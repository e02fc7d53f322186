// Decode ROS 2 CDR messages with Foxglove's stock decoder (@foxglove/rosmsg2-serialization), independent of ours.
// Usage: node ros2_decode.js IN.json OUT.json; IN: {schema: "<msgdef text>", messages: ["<base64 CDR>", ...]}
"use strict";
const crypto = require("crypto");
const fs = require("fs");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

const [inPath, outPath] = process.argv.slice(2);
const input = JSON.parse(fs.readFileSync(inPath, "utf8"));
const reader = new MessageReader(parse(input.schema, { ros2: true }));
const out = input.messages.map((b64) => {
  const msg = reader.readMessage(Buffer.from(b64, "base64"));
  const data = Buffer.from(msg.data.buffer, msg.data.byteOffset, msg.data.byteLength);
  const u16 = (i) => (msg.is_bigendian ? data.readUInt16BE(i) : data.readUInt16LE(i));
  return {
    encoding: msg.encoding, height: msg.height, width: msg.width, step: msg.step, is_bigendian: msg.is_bigendian,
    stamp_ns: (BigInt(msg.header.stamp.sec) * 1000000000n + BigInt(msg.header.stamp.nanosec)).toString(),
    md5: crypto.createHash("md5").update(data).digest("hex"), n: data.length,
    centre_mm: u16(2 * ((msg.height >> 1) * msg.width + (msg.width >> 1))),
  };
});
fs.writeFileSync(outPath, JSON.stringify(out));
