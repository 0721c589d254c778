<nodes>
  <!-- a signalised junction whose approaches have different lane counts and turning lanes -->
  <node id="W" x="-150" y="0"/>
  <node id="J" x="0" y="0" type="traffic_light"/>
  <node id="E" x="150" y="0"/>
  <node id="N" x="0" y="150"/>
  <node id="S" x="0" y="-150"/>
</nodes>
