<?xml version="1.0" encoding="UTF-8"?>
<!-- Straight 3-lane road, 400 m along +x, split at x = 200 m so that a route
     crosses one (trivial) junction and exercises internal-lane chaining. -->
<nodes>
    <node id="s0" x="0.0" y="0.0" type="dead_end"/>
    <node id="s1" x="200.0" y="0.0" type="priority"/>
    <node id="s2" x="400.0" y="0.0" type="dead_end"/>
</nodes>
