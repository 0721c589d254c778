<nodes>
  <node id="a" x="0" y="0"/>
  <node id="b" x="100" y="0"/>
</nodes>
